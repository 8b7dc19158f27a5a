"""``pipeline keygen`` and ``pipeline update make`` through the real CLI (Typer runner)."""

from __future__ import annotations

import json
import stat

from typer.testing import CliRunner

from tests.flight_bundle.updates.kit import build_bundle, policy_files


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
