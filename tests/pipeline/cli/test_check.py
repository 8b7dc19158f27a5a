"""`pipeline check`: prints the resolved mission, or every problem on stderr with exit 2."""

from __future__ import annotations

import re
import shutil

from typer.testing import CliRunner

from pipeline.cli.app import app
from tests.conftest import MISSIONS

runner = CliRunner()


def test_check_lime_prints_units(lime_path):
    result = runner.invoke(app, ["check", str(lime_path), 'battery.capacity="10 W*h"'])
    assert result.exit_code == 0, result.output
    assert "battery.capacity" in result.stdout and "36000 J" in result.stdout
    assert "mission 'lime' is valid" in result.stdout


def test_check_bad_file_exits_nonzero_without_traceback(tmp_path):
    shutil.copytree(MISSIONS / "base", tmp_path / "base")
    bad = tmp_path / "bad.yaml"
    text = (MISSIONS / "lime.yaml").read_text()
    bad.write_text(re.sub(r'capacity: "[^"]+"', 'capcity: "20"', text))
    result = runner.invoke(app, ["check", str(bad)])
    assert result.exit_code == 2
    assert "did you mean 'capacity'?" in result.stderr
    assert "Traceback" not in result.stderr and result.stdout == ""


def test_debug_shows_the_exception(tmp_path):
    result = runner.invoke(app, ["--debug", "check", str(tmp_path / "missing.yaml")])
    assert result.exit_code != 0
    assert "mission file not found" in str(result.exception)


def test_help_is_complete():
    result = runner.invoke(app, ["--help"])
    assert result.exit_code == 0
    assert "check" in result.stdout
    sub = runner.invoke(app, ["check", "--help"])
    assert "Hydra overrides" in sub.stdout
