"""The reset's wheel draw (twin.starts): each wheel on its own, or every wheel at one saturation."""

from __future__ import annotations

import numpy as np
import pytest

from schemas.episode import InitialConditions
from schemas.loader import load_mission
from schemas.spacecraft import Range
from tests.conftest import MISSIONS
from twin.physics.wheels import has_null_space, minimum_norm_speeds
from twin.starts import WheelStarts


def _init(p: float, low: float = 0.85, high: float = 0.9) -> InitialConditions:
    return InitialConditions(wheel_speed_fraction=Range(low=-0.9, high=0.9), wheels_together=p,
                             wheels_together_saturation=Range(low=low, high=high))


def _starts(init: InitialConditions, axes: np.ndarray, max_speed: float = 600.0) -> WheelStarts:
    G = axes.T * 1.6e-5  # (3, W)
    speeds = np.full(axes.shape[0], max_speed)
    return WheelStarts(init, speeds, G, np.linalg.pinv(G), has_null_space(G))


ORTHOGONAL = np.eye(3)
PYRAMID = np.array([[s1 * np.sin(np.pi / 4) * np.cos(a), s1 * np.sin(np.pi / 4) * np.sin(a),
                     np.cos(np.pi / 4)] for s1, a in ((1, 0), (1, np.pi / 2), (1, np.pi),
                                                      (1, 3 * np.pi / 2))])
SKEWED4 = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [0.6, 0.3, 0.742]])
SKEWED4 = SKEWED4 / np.linalg.norm(SKEWED4, axis=1, keepdims=True)
SKEWED3 = np.array([[1, 0, 0.2], [0.1, 1, 0], [0.3, 0.2, 1]])
SKEWED3 = SKEWED3 / np.linalg.norm(SKEWED3, axis=1, keepdims=True)


@pytest.mark.parametrize("axes", [ORTHOGONAL, SKEWED3, PYRAMID], ids=["3-orth", "3-skew", "4-pyr"])
def test_together_puts_every_wheel_at_one_saturation_in_the_range(axes):
    starts = _starts(_init(1.0), axes)
    rng = np.random.default_rng(3)
    fracs = np.array([starts.draw(rng) for _ in range(400)]) / 600.0
    mags = np.abs(fracs)
    assert np.allclose(mags, mags[:, :1], atol=1e-12)  # one magnitude for every wheel
    assert mags.min() >= 0.85 and mags.max() <= 0.9
    assert mags[:, 0].max() - mags[:, 0].min() > 0.04  # spread over the range
    signs = np.sign(fracs)
    assert len({tuple(s) for s in signs}) > 1  # each wheel its own sign
    if has_null_space(axes.T):  # the minimum-norm split keeps every drawn pattern
        G = axes.T * 1.6e-5
        speeds = fracs * 600.0
        assert np.allclose(minimum_norm_speeds(speeds, G, np.linalg.pinv(G)), speeds)


def test_a_set_without_an_exact_pattern_gets_its_split_with_the_largest_wheel_at_s():
    starts = _starts(_init(1.0), SKEWED4)
    assert not starts.exact
    rng = np.random.default_rng(1)
    G = SKEWED4.T * 1.6e-5
    for _ in range(50):
        speeds = starts.draw(rng)
        largest = np.abs(speeds).max() / 600.0
        assert 0.85 <= largest <= 0.9
        assert np.allclose(minimum_norm_speeds(speeds, G, np.linalg.pinv(G)), speeds)


def test_the_probability_is_respected_and_the_draw_is_reproducible():
    starts = _starts(_init(0.25, 0.85, 0.9), ORTHOGONAL)
    draws = np.array([starts.draw(np.random.default_rng(seed)) for seed in range(4000)]) / 600
    mags = np.abs(draws)
    together = np.all(np.isclose(mags, mags[:, :1]), axis=1) & (mags[:, 0] >= 0.85)
    assert abs(together.mean() - 0.25) < 0.03  # 4000 draws: sd 0.007
    again = np.array([starts.draw(np.random.default_rng(seed)) for seed in range(4000)]) / 600
    assert np.array_equal(draws, again)


def test_without_together_the_draw_is_the_old_one():
    """probability 0 tosses no coin: a mission without it draws what it drew before."""
    starts = _starts(_init(0.0), ORTHOGONAL)
    got = starts.draw(np.random.default_rng(5))
    want = np.random.default_rng(5).uniform(-0.9, 0.9, 3) * 600.0
    assert np.array_equal(got, want)


def test_the_native_engine_resets_through_it():
    from twin.engines.native import NativeEngine

    mission = load_mission(MISSIONS / "lime.yaml", [
        "episode.initial.wheels_together=1",
        "episode.initial.wheels_together_saturation={low: 0.86, high: 0.88}"])
    engine = NativeEngine(mission, 8, 3600.0)
    engine.reset(np.arange(8), [np.random.default_rng(i) for i in range(8)])
    fracs = np.abs(engine.state.wheel_speeds / engine.plant.wheel_max_speed)
    assert np.allclose(fracs, fracs[:, :1]) and fracs.min() >= 0.86 and fracs.max() <= 0.88


def test_a_saturation_range_past_the_limit_is_refused():
    with pytest.raises(ValueError, match="saturations within"):
        _init(1.0, 0.9, 1.0)
