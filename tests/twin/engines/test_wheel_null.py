"""A wheel set with a null space (sixu's four-wheel pyramid) starts, and stays, at the
minimum-norm split of its momentum on every engine; three-wheel sets are untouched."""

from __future__ import annotations

import numpy as np
import pytest

import twin.starts as starts
from schemas.loader import load_mission
from twin.baselines import RuleBasedPolicy
from twin.core import TwinCore
from twin.physics.wheels import has_null_space, minimum_norm_speeds
from twin.plant import Plant

#: sixu's pyramid: rw_a + rw_c - rw_b - rw_d holds no momentum.
NULL = np.array([1.0, -1.0, 1.0, -1.0]) / 2.0


def _mission(request, name, *overrides):
    return load_mission(request.config.rootpath / "missions" / f"{name}.yaml", list(overrides))


def _reset(mission, n=16, seed=0) -> TwinCore:
    core = TwinCore(mission, n, 5 * 86400.0)
    for i in range(n):
        core.seed(i, seed + i)
    core.reset(np.arange(n))
    return core


def test_minimum_norm_speeds_keep_the_momentum_and_drop_the_null_part(request):
    p = Plant.from_mission(_mission(request, "sixu"))
    assert has_null_space(p.wheel_matrix)
    rng = np.random.default_rng(1)
    speeds = rng.uniform(-1.0, 1.0, (50, 4)) * p.wheel_max_speed
    out = minimum_norm_speeds(speeds, p.wheel_matrix, p.wheel_pinv)
    np.testing.assert_allclose(out @ p.wheel_matrix.T, speeds @ p.wheel_matrix.T, rtol=1e-12,
                               atol=1e-15)
    np.testing.assert_allclose(out @ NULL, 0.0, atol=1e-9)
    # the null part is what was removed, so the result is the smallest with that momentum
    np.testing.assert_allclose(speeds - out, np.outer(speeds @ NULL, NULL), atol=1e-9)
    assert np.all(np.linalg.norm(out, axis=1) <= np.linalg.norm(speeds, axis=1) + 1e-12)
    np.testing.assert_allclose(minimum_norm_speeds(out, p.wheel_matrix, p.wheel_pinv), out,
                               atol=1e-9)


ENGINES = [["twin.fidelity=fast"], ["twin.fidelity=high"], ["twin.engine=basilisk"]]


@pytest.mark.parametrize("overrides", ENGINES, ids=["fast", "high", "basilisk"])
def test_a_pyramid_resets_without_null_motion(request, overrides):
    if "twin.engine=basilisk" in overrides:
        pytest.importorskip("Basilisk")
    mission = _mission(request, "sixu", *overrides)
    core = _reset(mission, n=4 if "twin.engine=basilisk" in overrides else 16)
    speeds = core.engine.state.wheel_speeds
    limit = float(np.max(Plant.from_mission(mission).wheel_max_speed))
    assert np.max(np.abs(speeds @ NULL)) <= 1e-12 * limit
    assert np.max(np.abs(speeds)) > 0.05 * limit  # the draw's momentum is still there


def test_the_null_part_stays_zero_under_the_rule(request):
    """Every wheel torque is distributed minimum-norm, so nothing re-creates null motion."""
    mission = _mission(request, "sixu")
    core = _reset(mission, n=4, seed=3)
    rule = RuleBasedPolicy(mission)
    limit = float(np.max(core.engine.plant.wheel_max_speed))
    for _ in range(int(2 * 86400 / core.engine.interval_s)):
        core.engine.advance(rule.act_batch(core.engine.state, core.engine.plant))
        assert np.max(np.abs(core.engine.state.wheel_speeds @ NULL)) <= 1e-9 * limit


@pytest.mark.parametrize("name", ["lime", "twou"])
def test_three_wheel_sets_reset_as_before_bit_for_bit(request, name, monkeypatch):
    """lime (three orthogonal wheels) and twou (three skewed) have no null space: reset never
    calls the split, so their draws and rollouts are the code's before it, bit for bit."""
    def not_called(*args, **kwargs):
        raise AssertionError("minimum_norm_speeds called for a wheel set without a null space")

    monkeypatch.setattr(starts, "minimum_norm_speeds", not_called)  # the reset's draw
    mission = _mission(request, name)
    core = _reset(mission, n=4)
    assert not core.engine._wheel_null
    # the speeds are the plain draw: each copy's generator's first numbers, times the limit
    init = mission.episode.initial.wheel_speed_fraction
    for i in range(4):
        frac = np.random.default_rng(i).uniform(init.low, init.high, len(mission.reaction_wheels))
        np.testing.assert_array_equal(core.engine.state.wheel_speeds[i],
                                      frac * core.engine.plant.wheel_max_speed)
    for _ in range(3):
        core.step(np.arange(4) % len(mission.actions))
