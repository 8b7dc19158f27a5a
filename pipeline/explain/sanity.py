"""The validation sanity case nearest to an observation: the clear-cut case an operator can
compare a recommendation with ("the battery is low and the Sun is up: the gate checked that
the agent charges here, in 95 % of such states").

Distance is measured in operator features (fractions): for each feature a case's region bounds,
how far the observation lies outside the span (0 inside), summed; a lighting mismatch adds
:data:`LIGHTING_DISTANCE`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from pipeline.explain.groups import sunlit
from schemas.specs import ObservationSpec

#: Distance added when a case's lighting is not the observation's.
LIGHTING_DISTANCE = 1.0


@dataclass(frozen=True)
class NearestCase:
    """A sanity case of the validate report and how close an observation is to it.

    Attributes:
        name: Case name.
        rule: ``p(charge) >= 0.60`` or ``1 - p(desaturate) >= 0.60``.
        lighting: The case's lighting.
        distance: 0 when the observation lies inside the case's region and lighting.
        pass_rate: Share of the case's states on which the policy met the rule.
        passed: The case's verdict in the gate.
        agrees: Whether this recommendation follows the case's rule (None without probs).
    """

    name: str
    rule: str
    lighting: str
    distance: float
    pass_rate: float
    passed: bool
    agrees: bool | None


def operator_values(
    spec: ObservationSpec, obs: np.ndarray, wheel_names: Sequence[str] = ()
) -> dict[str, float]:
    """The sanity-case features of a normalised observation: ``battery_charge``,
    ``wheel_saturation`` (the largest wheel) and ``wheel_saturation[<wheel>]`` [fraction]."""
    obs = np.asarray(obs, dtype=np.float64)
    scale = np.array([c.scale for c in spec.components])
    raw = obs * scale
    out: dict[str, float] = {}
    features = {c.feature for c in spec.components}
    if "battery_charge_fraction" in features:
        out["battery_charge"] = float(raw[spec.index("battery_charge_fraction")])
    if "wheel_speed_fraction" in features:
        wheels = np.abs(raw[spec.feature_slice("wheel_speed_fraction")])
        out["wheel_saturation"] = float(np.max(wheels))
        for i, name in enumerate(wheel_names[: len(wheels)]):
            out[f"wheel_saturation[{name}]"] = float(wheels[i])
    return out


def nearest_case(
    cases: Sequence[Mapping[str, Any]],
    spec: ObservationSpec,
    obs: np.ndarray,
    probs: Mapping[str, float] | None = None,
    wheel_names: Sequence[str] = (),
) -> NearestCase | None:
    """The nearest of a validate report's ``sanity_cases`` (None when there are none).

    A region feature the observation cannot be read for (a named wheel without wheel names)
    counts as matched.
    """
    values = operator_values(spec, obs, wheel_names)
    lit = sunlit(spec, obs)
    best: NearestCase | None = None
    for case in cases:
        dist = 0.0
        for feature, (low, high) in case.get("region", {}).items():
            v = values.get(feature)
            if v is not None:
                dist += max(0.0, float(low) - v, v - float(high))
        lighting = case.get("lighting", "any")
        if lighting != "any" and lit is not None and (lighting == "sunlit") != lit:
            dist += LIGHTING_DISTANCE
        expect = case.get("mode") == "expect"
        rule = (f"{'p' if expect else '1 - p'}({case['action']}) >= "
                f"{float(case['min_probability']):.2f}")
        agrees = None
        if probs is not None and case["action"] in probs:
            p = float(probs[case["action"]])
            agrees = (p if expect else 1.0 - p) >= float(case["min_probability"])
        item = NearestCase(case["name"], rule, lighting, dist, float(case["pass_rate"]),
                           bool(case["passed"]), agrees)
        if best is None or item.distance < best.distance:
            best = item
    return best
