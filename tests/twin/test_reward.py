"""Reward terms conditioned on a healthy start of step (``battery_above`` / ``wheels_below``)."""

from __future__ import annotations

import numpy as np
import pytest

from schemas.errors import ConfigError
from schemas.loader import load_mission
from twin.core import TwinCore

TERMS = (
    "reward.terms=[{kind: survival, weight: 1.0},"
    " {kind: mode_time, action: desaturate, wheels_below: 0.3, weight: -1.0},"
    " {kind: mode_time, action: charge, battery_above: 0.95, weight: -1.0}]"
)


def _core(lime_path, charge: float, wheels: float) -> TwinCore:
    mission = load_mission(lime_path, [
        TERMS,
        f"battery.initial_charge={{low: {charge}, high: {charge}}}",
        f"episode.initial.wheel_speed_fraction={{low: {wheels}, high: {wheels}}}",
    ])
    core = TwinCore(mission, 3, 86400.0)
    for i in range(3):
        core.seed(i, i)
    core.reset(np.arange(3))
    return core


def test_a_conditioned_term_counts_only_steps_that_begin_healthy(lime_path):
    f = 300.0 / 86400.0
    # full battery, low wheels: desaturating and charging are both "leave it alone" cases
    b = _core(lime_path, 0.99, 0.1).step(np.array([0, 1, 2]))
    assert np.allclose(b.terms["reward/mode_time:desaturate"], [0.0, 0.0, -f])
    assert np.allclose(b.terms["reward/mode_time:charge"], [0.0, -f, 0.0])
    # half-empty battery, wheels at 60 %: neither condition holds, neither action costs
    b = _core(lime_path, 0.5, 0.6).step(np.array([0, 1, 2]))
    assert np.allclose(b.terms["reward/mode_time:desaturate"], 0.0)
    assert np.allclose(b.terms["reward/mode_time:charge"], 0.0)
    assert np.allclose(b.reward, f)  # survival only


def test_a_condition_on_a_term_it_does_not_apply_to_is_refused(lime_path):
    with pytest.raises(ConfigError, match="condition intervention and mode_time terms only"):
        load_mission(lime_path, ["reward.terms=[{kind: survival, weight: 1.0, battery_above: 0.5}]"])


def test_momentum_high_counts_the_body_tumble_that_wheel_high_misses(lime_path):
    mission = load_mission(lime_path, [
        "reward.terms=[{kind: wheel_high, threshold: 0.5, weight: -1.0},"
        " {kind: momentum_high, threshold: 0.5, weight: -1.0}]",
        "episode.initial.wheel_speed_fraction={low: 0.0, high: 0.0}",
    ])
    core = TwinCore(mission, 2, 86400.0)
    for i in range(2):
        core.seed(i, 7 + i)
    core.reset(np.arange(2))
    p = core.plant
    capacity = float(np.min(p.wheel_Js * p.wheel_max_speed))
    # copy 0 tumbles about x with 0.8 of a wheel's capacity in the body; copy 1 is still
    core.engine.state.omega_B[0] = [0.8 * capacity / p.inertia[0], 0.0, 0.0]
    core.engine.state.omega_B[1] = 0.0
    b = core.step(np.array([0, 0]))  # drift: no wheel torque
    s = core.engine.state
    level = np.linalg.norm(p.inertia * s.omega_B + s.wheel_speeds @ p.wheel_matrix.T, axis=-1)
    level /= capacity
    assert level[0] > 0.7 and level[1] < 0.2  # the tumble is still there after the step
    f = 300.0 / 86400.0
    assert np.max(np.abs(s.wheel_speeds) / p.wheel_max_speed) < 0.5
    assert np.allclose(b.terms["reward/wheel_high"], 0.0)
    expected = -f * np.maximum(0.0, level - 0.5) / 0.5
    assert np.allclose(b.terms["reward/momentum_high"], expected, rtol=1e-9, atol=0.0)
    assert b.terms["reward/momentum_high"][0] < 0.0 and b.terms["reward/momentum_high"][1] == 0.0
