"""The validate stage's default cases, derived from the mission's wheels and the operator's rule.

The default sanity cases ask for what the mission's rule-based policy does
(:class:`twin.baselines.RuleBasedPolicy`): it dumps momentum once the total momentum
``|G Js Omega|`` passes ``wheels_high`` of the smallest wheel's capacity (sunlit) or
``wheels_critical`` (always), and otherwise charges a low, sunlit battery. A case region is
written in per-wheel saturation (every wheel at ``s`` of its limit, each keeping its sign), so
what momentum a region holds depends on the wheel geometry: three orthogonal wheels all at
``s`` hold ``sqrt(3) s``; a pyramid can hold none (its null space). The cases' wheel bounds are
therefore worked out from the geometry (``mission`` below is a
:class:`~schemas.mission.MissionConfig`, which calls this module):

- "wheels low" (charge a low battery; do not dump): every wheel up to ``wheels_high / k_max``,
  where ``k_max`` is the most momentum any sign pattern of equal saturations holds, rounded
  down to 5 %: below it the rule never dumps;
- "wheels high" (dump): from ``wheels_critical / k_min`` (``k_min`` over the sign patterns that
  hold momentum at all), and never below the schema's 85 %.

A mission that writes its own ``validate.sanity_cases`` keeps them; ``pipeline check`` states
the cases in words and scores each on the rule-based policy.
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import numpy as np

from schemas.validate_settings import DEFAULT_SANITY_CASES, SanityCase, Span, ValidateSettings

#: The rule-based policy's dumping levels (``twin.baselines.RuleBasedPolicy``'s defaults).
RULE_WHEELS_HIGH = 0.5
RULE_WHEELS_CRITICAL = 0.8
#: Wheel bounds are rounded to this step (operators read cases in whole 5 % steps).
STEP = 0.05
_HIGH_FLOOR = 0.85


def momentum_factors(mission: Any) -> tuple[float, float]:
    """``(k_max, k_min)``: total momentum per smallest wheel capacity with every wheel at its
    limit, over the sign patterns of the wheels (``k_min`` over those that hold any)."""
    wheels = mission.reaction_wheels
    H = np.array([w.axis_B for w in wheels]).T * np.array([w.max_momentum_Nms for w in wheels])
    capacity = min(w.max_momentum_Nms for w in wheels)
    norms = [float(np.linalg.norm(H @ np.array(signs))) / capacity
             for signs in itertools.product((1.0, -1.0), repeat=len(wheels))]
    held = [n for n in norms if n > 1e-6]
    return max(norms), min(held) if held else 0.0


def wheel_bounds(mission: Any) -> tuple[float, float]:
    """``(low, high)``: the "wheels low" regions end at ``low``, "wheels high" starts at
    ``high`` (see the module docstring)."""
    k_max, k_min = momentum_factors(mission)
    low = max(STEP, math.floor(RULE_WHEELS_HIGH / k_max / STEP + 1e-9) * STEP)
    high = _HIGH_FLOOR
    if k_min > 0:
        high = min(1.0 - STEP, max(high, math.ceil(RULE_WHEELS_CRITICAL / k_min / STEP - 1e-9)
                                   * STEP))
    return round(low, 4), round(high, 4)


#: Default cases whose answer turns on the rule's dumping level: "wheels low" and "wheels high".
_LOW_CASES = ("battery_low_sunlit_charge", "wheels_low_not_desaturate")
_HIGH_CASES = ("wheels_high_desaturate",)


def _with_wheels(case: SanityCase, low: float, high: float) -> SanityCase:
    span = case.region["wheel_saturation"]
    if case.name in _LOW_CASES:
        new = Span(low=span.low, high=low)
    elif case.name in _HIGH_CASES:
        new = Span(low=high, high=span.high)
    else:
        return case
    return case.model_copy(update={"region": {**case.region, "wheel_saturation": new}})


def derived_validate(mission: Any) -> ValidateSettings:
    """``mission``'s validate section with the default sanity cases' wheel bounds derived
    from its wheels; a section that lists its own cases is returned as it is."""
    settings = mission.validate_
    if "sanity_cases" in settings.model_fields_set:
        return settings
    low, high = wheel_bounds(mission)
    cases = tuple(_with_wheels(c, low, high) for c in DEFAULT_SANITY_CASES)
    return settings.model_copy(update={"sanity_cases": cases})
