"""``pipeline validate``: errors reach the user as one line and exit 2."""

from __future__ import annotations

from typer.testing import CliRunner

from pipeline.cli.app import app


def test_validate_without_a_policy_says_where_it_looked(lime_path, tmp_path):
    result = CliRunner().invoke(app, ["validate", str(lime_path), "--policy", str(tmp_path)])
    assert result.exit_code == 2
    assert "no trained policy found" in result.output
    assert "hint: pass a train stage output dir" in result.output


def test_parity_only_needs_a_bundle(lime_path, tmp_path):
    args = ["validate", str(lime_path), "--policy", str(tmp_path), "--parity-only"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 2
    assert "--parity-only: give the bundle to compare with --bundle PATH" in result.output
