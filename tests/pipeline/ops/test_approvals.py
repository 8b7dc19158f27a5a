"""The ground's approval file maker (pipeline/ops/approvals.py) and its CLI paths."""

from __future__ import annotations

import json
import stat

import pytest
from typer.testing import CliRunner

from schemas.errors import UpdateError
from tests.flight_bundle.updates.approval_kit import approval_kit, operator_key


@pytest.fixture
def akit(tmp_path, lime):
    return approval_kit(tmp_path, lime)


def _row(cycle=12, t=120.0, action="charge"):
    return {"cycle": cycle, "time [s]": t, "action": action}


def test_make_approvals_signs_with_the_operators_key_for_the_bundle(akit):
    from flight_bundle.updates.signature import PublicKey, bundle_id, verify_manifest
    from pipeline.ops.approvals import approval_for, make_approvals
    from schemas.update import ApprovalFile, UpdateManifest

    a = approval_for(_row(), "bob", 900.0, note="pass 14")
    assert (a.cycle, a.time_s, a.action, a.expires_s) == (12, 120.0, "charge", 1020.0)
    out = make_approvals(akit["bundle"], [a], operator_key(akit, "bob"), akit["tmp"] / "a1")
    m = UpdateManifest.model_validate_json((out / "update.json").read_text())
    assert m.kind == "approval" and m.bundle_id == bundle_id(akit["bundle"])
    pub = PublicKey.from_json((akit["keys"] / "operators" / "bob.json").read_text(), "bob")
    assert m.key_id == pub.key_id
    verify_manifest(m, pub, "a1")
    assert ApprovalFile.model_validate_json((out / "approvals.json").read_bytes()).approvals == (a,)
    assert "1 approval(s) by bob" in m.description


@pytest.mark.parametrize("case, match", [
    ("none", "none given"),
    ("other_operator", "cannot be signed with 'alice''s key"),
    ("update_key", "no operator's approval key"),
    ("twice", "ids listed twice"),
    ("too_many", "too_many"),
])
def test_make_approvals_refuses_what_the_satellite_would(akit, case, match):
    from pipeline.ops.approvals import approval_for, make_approvals

    a = approval_for(_row(), "alice", 60.0)
    approvals, key = [a], operator_key(akit, "alice")
    if case == "none":
        approvals = []
    elif case == "other_operator":
        approvals = [a, approval_for(_row(13, 130.0), "bob", 60.0)]
    elif case == "update_key":
        key = akit["keys"]
    elif case == "twice":
        approvals = [a, a]
    elif case == "too_many":
        approvals = [approval_for(_row(i, 10.0 * i), "alice", 60.0) for i in range(129)]
    with pytest.raises(UpdateError, match=match):
        make_approvals(akit["bundle"], approvals, key, akit["tmp"] / "out")
    assert not (akit["tmp"] / "out").exists()


def test_approval_for_a_refused_record_or_a_bare_row_says_why():
    from pipeline.ops.approvals import approval_for

    with pytest.raises(UpdateError, match="has no action"):
        approval_for(_row(action=None), "alice", 60.0)
    with pytest.raises(UpdateError, match="has no 'cycle'"):
        approval_for({"time_s": 1.0, "action": "charge"}, "alice", 60.0)


def test_keygen_operator_and_update_make_approval_through_the_cli(tmp_path, lime):
    from pipeline.cli.app import app
    from schemas.update import UpdateManifest
    from tests.flight_bundle.updates.kit import build_bundle

    runner = CliRunner()
    keys = tmp_path / "keys"
    assert runner.invoke(app, ["keygen", "--out", str(keys)]).exit_code == 0
    res = runner.invoke(app, ["keygen", "--out", str(keys), "--operator", "alice"])
    assert res.exit_code == 0, res.output
    secret = keys / "operators" / "alice.secret"
    assert stat.S_IMODE(secret.stat().st_mode) == 0o600
    again = runner.invoke(app, ["keygen", "--out", str(keys), "--operator", "alice"])
    assert again.exit_code == 2 and "already has a key" in again.output
    bad = runner.invoke(app, ["keygen", "--out", str(keys), "--operator", "../x"])
    assert bad.exit_code == 2 and "not a plain name" in bad.output
    bundle = build_bundle(tmp_path, lime, keys)  # lists alice from keys/operators/
    settings = json.loads((bundle / "updates.json").read_text())
    assert list(settings["approvals"]["operators"]) == ["alice"]
    body = {"approvals": [{"id": "ab" * 8, "cycle": 3, "time_s": 30.0, "action": "charge",
                           "operator": "alice", "expires_s": 90.0}]}
    src = tmp_path / "approvals.json"
    src.write_text(json.dumps(body))
    res = runner.invoke(app, ["update", "make", "approval", str(src), "--bundle", str(bundle),
                              "--key", str(secret), "--out", str(tmp_path / "u")])
    assert res.exit_code == 0, res.output
    m = UpdateManifest.model_validate_json((tmp_path / "u" / "update.json").read_text())
    assert m.kind == "approval"
    body["approvals"][0]["operator"] = "bob"
    src.write_text(json.dumps(body))
    res = runner.invoke(app, ["update", "make", "approval", str(src), "--bundle", str(bundle),
                              "--key", str(secret), "--out", str(tmp_path / "u2")])
    assert res.exit_code == 2 and "approvals by ['bob']" in res.output


def test_make_config_update_writes_the_authority_drop_in_with_phases(akit):
    from flight_bundle.bundle import load_bundle
    from flight_bundle.updates.validation import build_changes
    from pipeline.signing import authority_update, make_config_update
    from schemas.update import ActionPhase, RuntimeConfigUpdate

    config = authority_update({"charge": ActionPhase(phase="autonomous", evidence="cd" * 32),
                               "drift": ActionPhase(phase="recommend")})
    m = make_config_update(config, bundle=akit["bundle"], key=akit["keys"],
                           out_dir=akit["tmp"] / "promote", version=11)
    assert m.kind == "config" and m.version == 11
    data = (akit["tmp"] / "promote" / "runtime_config.json").read_bytes()
    got = RuntimeConfigUpdate.model_validate_json(data)
    assert got.authority.of("charge") == "autonomous" and got.phases["charge"].number == 6
    changes = build_changes("config", {"runtime_config.json": data}, load_bundle(akit["bundle"]))
    assert changes.phases["charge"].evidence == "cd" * 32
    with pytest.raises(UpdateError, match="not the one bundle"):  # an operator key cannot
        make_config_update(config, bundle=akit["bundle"], key=operator_key(akit, "alice"),
                           out_dir=akit["tmp"] / "promote-2", version=12)
