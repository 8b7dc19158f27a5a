"""load_bundle verifies every hash and refuses a tampered bundle with the reason."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys

import pytest

from flight_bundle import load_bundle
from flight_bundle.onboard_cli import main as cli_main
from schemas.errors import BundleError


@pytest.fixture
def copy(built, tmp_path):
    target = tmp_path / "bundle"
    shutil.copytree(built.directory, target)
    return target


def test_loads_directory_and_archive(built, lime):
    for source in (built.directory, built.archive):
        b = load_bundle(source)
        assert b.manifest.mission == "lime"
        assert b.observation_spec.names == lime.observation_spec.names
        assert b.action_spec.names == ("drift", "charge", "desaturate")
        assert b.authority.of("charge") == "recommend"
        assert b.instructions["drift"] == ("task queue <- empty",)
        assert set(b.manifest.files) >= {"policy.npz", "translator.json", "authority.json"}
        assert "numpy" in b.manifest.packages and "torch" in b.manifest.packages


def test_altered_file_is_refused_by_name(copy):
    path = copy / "translator.json"
    data = json.loads(path.read_text())
    data["columns"][0]["si_factor"] = 1000.0
    path.write_text(json.dumps(data))
    with pytest.raises(BundleError, match=r"translator.json: sha256 .* does not match .*altered"):
        load_bundle(copy)


def test_missing_and_extra_files_are_refused(copy):
    (copy / "authority.json").unlink()
    (copy / "evil.py").write_text("print('hi')")
    with pytest.raises(BundleError) as info:
        load_bundle(copy)
    assert "authority.json: listed in the manifest but missing" in str(info.value)
    assert "evil.py: not listed in the manifest" in str(info.value)


def test_no_manifest_and_no_such_path(copy, tmp_path):
    (copy / "manifest.json").unlink()
    with pytest.raises(BundleError, match="no manifest.json; this is not a flight bundle"):
        load_bundle(copy)
    with pytest.raises(BundleError, match="no such bundle"):
        load_bundle(tmp_path / "nowhere")


def test_damaged_archive_is_refused(built, tmp_path):
    data = bytearray(built.archive.read_bytes())
    data[len(data) // 2] ^= 0xFF
    bad = tmp_path / "bad.tar.zst"
    bad.write_bytes(bytes(data))
    with pytest.raises(BundleError):
        load_bundle(bad)
    junk = tmp_path / "junk.tar.zst"
    junk.write_bytes(b"not a bundle at all")
    with pytest.raises(BundleError, match="not a zstd-compressed bundle archive"):
        load_bundle(junk)


def test_manifest_edited_to_match_is_still_consistent_checked(copy):
    """Re-hashing a file whose contents break the specs is caught by the consistency check."""
    import hashlib

    spec = json.loads((copy / "action_spec.json").read_text())
    spec["actions"] = spec["actions"][:2]
    data = json.dumps(spec).encode()
    (copy / "action_spec.json").write_bytes(data)
    manifest = json.loads((copy / "manifest.json").read_text())
    manifest["files"]["action_spec.json"] = hashlib.sha256(data).hexdigest()
    (copy / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(BundleError, match="inconsistent bundle: policy.json action_names"):
        load_bundle(copy)


def test_verify_cli(built, copy, capsys):
    assert cli_main(["verify", str(built.archive)]) == 0
    assert "files verified (sha256)" in capsys.readouterr().out
    (copy / "policy.npz").write_bytes(b"x")
    assert cli_main(["verify", str(copy)]) == 2
    assert "policy.npz: sha256" in capsys.readouterr().err


def test_verify_console_script_exit_code(built, copy):
    (copy / "downlink.json").write_text("{}")
    ok = subprocess.run(
        [sys.executable, "-m", "flight_bundle.onboard_cli", "verify", str(built.directory)],
        capture_output=True, text=True, timeout=60,
    )
    bad = subprocess.run(
        [sys.executable, "-m", "flight_bundle.onboard_cli", "verify", str(copy)],
        capture_output=True, text=True, timeout=60,
    )
    assert ok.returncode == 0, ok.stderr
    assert bad.returncode == 2 and "downlink.json" in bad.stderr and "Traceback" not in bad.stderr
