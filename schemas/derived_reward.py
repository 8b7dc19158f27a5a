"""The default reward, derived from the mission's own thresholds when the file writes none.

Survival and failure alone say nothing an agent can read its battery or wheels by: every
surviving policy scores the same, so training keeps its first checkpoint (the clone) and the
agent never learns what the operator's rule does in the states its episodes rarely reach. The
default is lime's reward (``missions/lime.yaml``'s rationale says why each term is there),
with the numbers that depend on the mission taken from it (``mission`` below is a
:class:`~schemas.mission.MissionConfig`):

- survival 1, failure -2;
- ``battery_low`` below :data:`BATTERY_LOW` (the charge an eclipse's recovery dips under on a
  LEO CubeSat), weight -3;
- ``wheel_high`` above the rule-based policy's dumping level (:data:`RULE_WHEELS_HIGH`),
  weight -10;
- ``mode_time`` of the mission's desaturate action while every wheel is below where the
  "wheels low" case ends plus :data:`STEP` (:func:`schemas.derived_cases.wheel_bounds`),
  weight -0.3: no dumping a healthy wheel set;
- ``mode_time`` of its charge action while the battery is above where the "battery full" case
  starts minus :data:`STEP`, weight -1: no charging a full battery.

A term whose action the mission does not have is left out. A file that writes ``reward:``
keeps it as written.
"""

from __future__ import annotations

from typing import Any

from schemas.derived_cases import RULE_WHEELS_HIGH, STEP, wheel_bounds
from schemas.episode import Reward, RewardTerm
from schemas.validate_settings import DEFAULT_SANITY_CASES

#: [fraction] The dense battery penalty's threshold.
BATTERY_LOW = 0.8
_FULL_CASE = "battery_full_not_charge"


def _full_start() -> float:
    case = next(c for c in DEFAULT_SANITY_CASES if c.name == _FULL_CASE)
    return float(case.region["battery_charge"].low)


def resolve_reward(mission: Any) -> tuple[Reward, list[str]]:
    """``mission.reward``, or the derived default when the file wrote none, and the derived
    terms in words (empty when nothing was derived)."""
    if "reward" in mission.model_fields_set:
        return mission.reward, []
    kinds = {a.kind: a.name for a in mission.actions}
    low, _ = wheel_bounds(mission)
    healthy_wheels = round(low + STEP, 4)
    full = round(_full_start() - STEP, 4)
    terms = [RewardTerm(kind="survival", weight=1.0), RewardTerm(kind="failure", weight=-2.0),
             RewardTerm(kind="battery_low", threshold=BATTERY_LOW, weight=-3.0),
             RewardTerm(kind="wheel_high", threshold=RULE_WHEELS_HIGH, weight=-10.0)]
    notes = ["survival 1, failure -2",
             f"battery_low below {BATTERY_LOW:.0%} -3 (an eclipse's recovery dips under it)",
             f"wheel_high above {RULE_WHEELS_HIGH:.0%} -10 (the rule's dumping level)"]
    if "desaturate" in kinds:
        terms.append(RewardTerm(kind="mode_time", action=kinds["desaturate"],
                                wheels_below=healthy_wheels, weight=-0.3))
        notes.append(f"{kinds['desaturate']} with every wheel below {healthy_wheels:.0%} -0.3 "
                     "(5 % past where the wheels-low case ends)")
    if "charge" in kinds:
        terms.append(RewardTerm(kind="mode_time", action=kinds["charge"], battery_above=full,
                                weight=-1.0))
        notes.append(f"{kinds['charge']} with the battery above {full:.0%} -1 "
                     "(5 % below where the battery-full case starts)")
    rationale = ("derived from the mission (schemas/derived_reward.py): lime's reward with the "
                 "mission's own thresholds")
    return Reward(terms=tuple(terms), rationale=rationale), notes


def derived_reward_lines(mission: Any) -> list[str]:
    """``pipeline check``'s lines for a derived reward (none when the file wrote one)."""
    notes = mission.reward_derived
    return ["reward derived from the mission:", *(f"  {n}" for n in notes)] if notes else []
