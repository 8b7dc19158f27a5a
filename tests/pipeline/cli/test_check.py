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


def test_check_tells_the_story_in_lines_that_fit(lime_path):
    result = runner.invoke(app, ["check", str(lime_path), 'episode.duration="1 day"'])
    assert result.exit_code == 0, result.output
    out = result.stdout
    assert "ascending node at" in out and "eclipse" in out and "longest" in out
    assert "each action held alone" in out and "DoD, longest eclipse" in out
    # Piped, a row is one line: the description is not folded at 80 columns.
    assert any("description" in line and "torque rods." in line for line in out.splitlines())
    bare = runner.invoke(app, ["check", str(lime_path), "--no-story"])
    assert bare.exit_code == 0 and "each action held alone" not in bare.stdout
