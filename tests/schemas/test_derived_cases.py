"""The default sanity cases' wheel bounds, derived from the wheel geometry and the rule."""

from __future__ import annotations

import math

import pytest

from schemas.derived_cases import momentum_factors, wheel_bounds
from schemas.loader import load_mission
from schemas.validate_settings import DEFAULT_SANITY_CASES
from tests.conftest import MISSIONS


def _wheels(mission) -> dict[str, tuple[float, float]]:
    return {c.name: (c.region["wheel_saturation"].low, c.region["wheel_saturation"].high)
            for c in mission.validate_settings.sanity_cases}


def test_three_orthogonal_wheels_end_wheels_low_at_25_percent():
    # All three at s hold sqrt(3) s: the rule dumps past 0.5, so "low" ends at 0.5 / 1.73 -> 25 %,
    # the bound lime's hand-written cases use.
    twou = load_mission(MISSIONS / "twou.yaml")
    assert momentum_factors(twou) == pytest.approx((math.sqrt(3), math.sqrt(3)))
    assert wheel_bounds(twou) == (0.25, 0.85)
    wheels = _wheels(twou)
    assert wheels["battery_low_sunlit_charge"] == (0.0, 0.25)
    assert wheels["wheels_low_not_desaturate"] == (0.0, 0.25)
    assert wheels["wheels_high_desaturate"] == (0.85, 1.0)
    assert wheels["battery_full_not_charge"] == (0.0, 0.5)  # no dumping decision in it
    lime = load_mission(MISSIONS / "lime.yaml")
    assert _wheels(lime)["battery_low_sunlit_charge"] == (0.0, 0.25)


def test_a_pyramid_holds_more_and_has_a_null_space():
    # Four wheels 45 deg from z: all alike hold 2 sqrt(2) of one wheel; the alternating pattern
    # holds nothing (skipped for k_min).
    sixu = load_mission(MISSIONS / "sixu.yaml")
    k_max, k_min = momentum_factors(sixu)
    assert k_max == pytest.approx(2 * math.sqrt(2), rel=1e-3)
    assert k_min == pytest.approx(2.0, rel=1e-3)
    assert wheel_bounds(sixu) == (0.15, 0.85)


def test_a_mission_that_writes_its_cases_keeps_them():
    cases = ('validate.sanity_cases=[{name: mine, expect: charge, '
             'region: {wheel_saturation: {low: 0, high: 0.5}}}]')
    twou = load_mission(MISSIONS / "twou.yaml", [cases])
    assert _wheels(twou) == {"mine": (0.0, 0.5)}
    assert len(DEFAULT_SANITY_CASES) == 4
