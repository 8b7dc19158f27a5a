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
