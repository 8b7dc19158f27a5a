"""`pipeline telemetry` and `pipeline check` with an ``uncertainty:`` section: the written
columns carry the sensor errors the twin's observation had; check prints the section."""

from __future__ import annotations

import numpy as np
from typer.testing import CliRunner

from pipeline.cli.app import app
from schemas.loader import load_mission
from tests.conftest import MISSIONS

NOISE = ('uncertainty.sensors={RW2_SPEED: {noise: "30 rpm"}, '
         'EPS_BATT_I: {bias: {uniform: {low: "50 mA", high: "60 mA"}}}}')


def test_a_rollout_writes_the_sensor_errors_into_their_columns_only():
    from pipeline.telemetry_writer import rollout

    clean, _ = rollout(load_mission(MISSIONS / "lime.yaml"), seed=3, duration_s=3600.0)
    noisy, _ = rollout(load_mission(MISSIONS / "lime.yaml", [NOISE]), seed=3, duration_s=3600.0)
    assert len(clean) == len(noisy) == 13
    for column in clean[0]:
        a = np.array([r[column] for r in clean])
        b = np.array([r[column] for r in noisy])
        if column == "RW2_SPEED":
            assert 10.0 < np.std(b - a) < 60.0  # rpm, around the declared 30
        elif column == "EPS_BATT_I":
            bias = b - a  # mA, one draw for the episode
            assert np.all((bias > 49.9) & (bias < 60.1)) and np.ptp(bias) < 1e-6
        else:
            np.testing.assert_array_equal(a, b, err_msg=column)


def test_check_prints_the_section():
    runner = CliRunner()
    result = runner.invoke(app, ["check", str(MISSIONS / "lime.yaml"), "--no-story", NOISE])
    assert result.exit_code == 0, result.output
    assert "uncertainty: drawn afresh for every episode from its seed" in result.stdout
    assert "sensors.RW2_SPEED: noise std 3.14159 rad/s" in result.stdout
    assert "sensors.EPS_BATT_I: bias uniform(0.05 A .. 0.06 A)" in result.stdout
    plain = runner.invoke(app, ["check", str(MISSIONS / "lime.yaml"), "--no-story"])
    assert "uncertainty: none" in plain.stdout and "uncertainty.inertia" not in plain.stdout
