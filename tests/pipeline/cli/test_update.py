"""``pipeline keygen`` and ``pipeline update make`` through the real CLI (Typer runner)."""

from __future__ import annotations

import json
import stat

import pytest
from typer.testing import CliRunner

from schemas.errors import UpdateError
from tests.flight_bundle.updates.kit import REASONS, build_bundle, hostile_npz, policy_files


def _app():
    from pipeline.cli.app import app

    return app


def test_keygen_then_update_make_writes_a_signed_update_the_bundle_accepts(tmp_path, lime):
    from flight_bundle.updates.signature import load_public_key, verify_manifest
    from schemas.update import UpdateManifest

    runner = CliRunner()
    keys = tmp_path / "keys"
    res = runner.invoke(_app(), ["keygen", "--out", str(keys)])
    assert res.exit_code == 0, res.output
    assert stat.S_IMODE((keys / "update_key.secret").stat().st_mode) == 0o600
    again = runner.invoke(_app(), ["keygen", "--out", str(keys)])
    assert again.exit_code == 2 and "already exists" in again.output
    bundle = build_bundle(tmp_path, lime, keys)
    npz, meta = policy_files(lime, seed=1)
    (tmp_path / "p.npz").write_bytes(npz)
    (tmp_path / "p.json").write_bytes(meta)
    out = tmp_path / "upd"
    res = runner.invoke(_app(), ["update", "make", "policy", str(tmp_path / "p.npz"),
                                 str(tmp_path / "p.json"), "--bundle", str(bundle), "--key",
                                 str(keys), "--out", str(out), "--version", "7"])
    assert res.exit_code == 0, res.output
    manifest = UpdateManifest.model_validate(json.loads((out / "update.json").read_text()))
    assert manifest.version == 7 and manifest.mission == "lime"
    verify_manifest(manifest, load_public_key(bundle), "upd")
    assert (out / "policy.npz").read_bytes() == npz


def test_update_make_errors_name_the_problem(tmp_path, lime):
    runner = CliRunner()
    keys = tmp_path / "keys"
    runner.invoke(_app(), ["keygen", "--out", str(keys)])
    bundle = build_bundle(tmp_path, lime, keys)
    res = runner.invoke(_app(), ["update", "make", "firmware", str(tmp_path), "--bundle",
                                 str(bundle), "--key", str(keys), "--out", str(tmp_path / "u")])
    assert res.exit_code == 2 and "KIND: expected one of" in res.output
    res = runner.invoke(_app(), ["update", "make", "policy", str(tmp_path / "missing.npz"),
                                 "--bundle", str(bundle), "--key", str(keys), "--out",
                                 str(tmp_path / "u")])
    assert res.exit_code == 2 and "takes 2 file(s)" in res.output


@pytest.fixture
def kit(tmp_path, lime):
    from pipeline.signing import keygen

    keygen(tmp_path / "keys")
    return {"tmp": tmp_path, "keys": tmp_path / "keys", "mission": lime,
            "bundle": build_bundle(tmp_path, lime, tmp_path / "keys")}


@pytest.mark.parametrize("kind", sorted(REASONS))
def test_update_make_refuses_what_the_satellite_would_naming_the_file(kit, kind):
    from typer.testing import CliRunner

    from pipeline.cli.app import app

    _, meta = policy_files(kit["mission"])
    src = kit["tmp"] / f"{kind}.npz"
    src.write_bytes(hostile_npz(kind, kit["mission"]))
    (kit["tmp"] / "p.json").write_bytes(meta)
    out = kit["tmp"] / "upd"
    res = CliRunner().invoke(app, ["update", "make", "policy", str(src), str(kit["tmp"] / "p.json"),
                                   "--bundle", str(kit["bundle"]), "--key", str(kit["keys"]),
                                   "--out", str(out), "--version", "5"])
    assert res.exit_code == 2, res.output
    text = " ".join(res.output.split())
    assert f"{kind}.npz" in text and "refused before signing" in text, text
    assert REASONS[kind].split(": ")[-1][:20] in text, text
    assert not out.exists() and not out.with_name("upd.partial").exists()


def test_update_make_refuses_a_non_finite_dry_run_other_names_and_oversize_files(kit):
    from pipeline.signing import make_update

    npz, meta = policy_files(kit["mission"], corrupt=True)
    (kit["tmp"] / "c.npz").write_bytes(npz)
    (kit["tmp"] / "c.json").write_bytes(meta)
    with pytest.raises(UpdateError, match="c.npz: refused before signing.*non-finite"):
        make_update("policy", [kit["tmp"] / "c.npz", kit["tmp"] / "c.json"], bundle=kit["bundle"],
                    key=kit["keys"], out_dir=kit["tmp"] / "u", version=6)
    bad = json.loads(meta)
    bad["action_names"] = bad["action_names"][:-1]
    (kit["tmp"] / "c.json").write_text(json.dumps(bad))
    with pytest.raises(UpdateError, match="c.json: refused before signing.*action_names"):
        make_update("policy", [kit["tmp"] / "c.npz", kit["tmp"] / "c.json"], bundle=kit["bundle"],
                    key=kit["keys"], out_dir=kit["tmp"] / "u", version=6)
    big = kit["tmp"] / "big.npz"
    with big.open("wb") as fh:
        fh.truncate(16 * 1024 * 1024 + 1)
    with pytest.raises(UpdateError, match="big.npz: 16777217 bytes, more than the bundle's "
                                          "max_file_bytes"):
        make_update("policy", [big, kit["tmp"] / "c.json"], bundle=kit["bundle"],
                    key=kit["keys"], out_dir=kit["tmp"] / "u", version=6)
    assert not (kit["tmp"] / "u").exists()
