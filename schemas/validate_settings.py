"""The ``validate:`` section: the input-space grids, sanity cases, monotone checks and the
survival comparison the validation gate scores, in operator units (percent)."""

from __future__ import annotations

import re
from typing import Literal

from pydantic import Field, field_validator, model_validator

from schemas.quantity import Q
from schemas.specs import Frozen

OPERATOR_FEATURES = ("wheel_saturation", "battery_charge")
"""Operator-unit features a grid axis, sanity region or monotone sweep may name.

``wheel_saturation`` is the largest wheel speed fraction, in percent of each wheel's maximum
safe speed: every wheel is set to that magnitude (each keeping its background sign).
``wheel_saturation[rw_x]`` sets one named wheel only; the others keep their background value.
``battery_charge`` is the battery charge fraction, in percent.
"""

_OPERATOR_FEATURE = r"^(wheel_saturation(\[[a-z][a-z0-9_]*\])?|battery_charge)$"
Lighting = Literal["sunlit", "eclipse", "any"]
Engine = Literal["native_fast", "native_high", "basilisk"]
#: What each ``validate.engines`` entry sets in the mission's ``twin:`` section.
ENGINE_TWIN: dict[str, dict[str, str]] = {
    "native_fast": {"engine": "native", "fidelity": "fast"},
    "native_high": {"engine": "native", "fidelity": "high"},
    "basilisk": {"engine": "basilisk"},
}
#: Older spellings still accepted in ``validate.engines``.
ENGINE_ALIASES = {"native": "native_fast"}


class Span(Frozen):
    """A closed range of an operator feature, in percent (``{low: "0 %", high: "10 %"}``).

    Attributes:
        low: [fraction] Lower bound (``"0 %"``; a bare number is a fraction, 0.1 = 10 %).
        high: [fraction] Upper bound.
    """

    low: Q("dimensionless")  # type: ignore[valid-type]
    high: Q("dimensionless")  # type: ignore[valid-type]

    @model_validator(mode="after")
    def _ordered(self) -> Span:
        if self.high < self.low:
            raise ValueError(f"expected low <= high, got low={self.low:.4g}, high={self.high:.4g}")
        if self.low < 0 or self.high > 1:
            raise ValueError(
                f"expected percentages within 0 % .. 100 %, got {self.low:.0%} .. {self.high:.0%}"
            )
        return self


class GridAxis(Frozen):
    """One axis of a validation grid.

    Attributes:
        feature: An operator feature (see :data:`OPERATOR_FEATURES`).
        low: [fraction] First grid value (``"0 %"``).
        high: [fraction] Last grid value (``"100 %"``).
        points: Grid values along the axis, ends included.
    """

    feature: str = Field(pattern=_OPERATOR_FEATURE)
    low: Q("dimensionless") = 0.0  # type: ignore[valid-type]
    high: Q("dimensionless") = 1.0  # type: ignore[valid-type]
    points: int = Field(default=21, ge=2, le=201)

    @model_validator(mode="after")
    def _ordered(self) -> GridAxis:
        Span(low=self.low, high=self.high)
        return self


class Grid(Frozen):
    """A 2-D slice of the input space; every other input comes from background states.

    Attributes:
        name: File-name stem of the grid's plots (``saturation_vs_battery``).
        x: Horizontal axis (default: wheel saturation, 0-100 %).
        y: Vertical axis (default: battery charge, 0-100 %).
        lighting: Background states used: ``any`` (default), ``sunlit`` or ``eclipse``.
    """

    name: str = Field(default="saturation_vs_battery", pattern=r"^[a-z][a-z0-9_]*$")
    x: GridAxis = GridAxis(feature="wheel_saturation")
    y: GridAxis = GridAxis(feature="battery_charge")
    lighting: Lighting = "any"

    @model_validator(mode="after")
    def _distinct(self) -> Grid:
        if self.x.feature == self.y.feature:
            raise ValueError(f"grid {self.name!r}: x and y both name {self.x.feature!r}")
        return self


class SanityCase(Frozen):
    """A clear-cut region of the input space and what the policy must (not) do there.

    A sampled state passes when p(expect) >= min_probability, or, for a forbidden action, when
    p(not forbid) = 1 - p(forbid) >= min_probability. The case passes when at least
    ``min_pass_rate`` of its samples pass. Actions are named by action name or, when no action
    has that name, by a unique action kind.

    Attributes:
        name: Case name used in the report.
        region: Operator feature -> span; features left out keep their background values.
        lighting: Background states drawn from: ``sunlit``, ``eclipse`` or ``any``.
        expect: The action expected in the region.
        forbid: An action that must not be chosen in the region.
        min_probability: Probability a sample needs to pass (see above).
        min_pass_rate: Fraction of samples that must pass.
        samples: States sampled uniformly in the region, each on a random background.
    """

    name: str = Field(pattern=r"^[a-z][a-z0-9_]*$")
    region: dict[str, Span]
    lighting: Lighting = "any"
    expect: str | None = None
    forbid: str | None = None
    min_probability: float = Field(default=0.5, gt=0, le=1)
    min_pass_rate: float = Field(default=0.9, gt=0, le=1)
    samples: int = Field(default=256, gt=0)

    @model_validator(mode="after")
    def _one_action(self) -> SanityCase:
        if (self.expect is None) == (self.forbid is None):
            raise ValueError(f"case {self.name!r}: give exactly one of expect or forbid")
        for key in self.region:
            if not re.match(_OPERATOR_FEATURE, key):
                raise ValueError(
                    f"case {self.name!r}: unknown region feature {key!r}; known: "
                    "wheel_saturation, wheel_saturation[<wheel name>], battery_charge"
                )
        return self


class MonotoneCheck(Frozen):
    """A monotone-response check: p(action) must rise along a sweep by at least ``margin``.

    ``rise`` is the mean probability over the last quarter of the sweep (in the ``toward``
    direction) minus the mean over the first quarter.

    Attributes:
        name: Check name used in the report.
        action: Action name (or unique kind) whose probability must rise.
        sweep: The operator feature swept.
        toward: ``high`` (p must rise as the feature rises) or ``low`` (as it falls).
        low: [fraction] Sweep start.
        high: [fraction] Sweep end.
        points: Sweep points.
        region: Other operator features held in these spans (sampled uniformly).
        lighting: Background states used.
        margin: Minimum rise of the probability.
    """

    name: str = Field(pattern=r"^[a-z][a-z0-9_]*$")
    action: str
    sweep: str = Field(pattern=_OPERATOR_FEATURE)
    toward: Literal["high", "low"] = "high"
    low: Q("dimensionless") = 0.0  # type: ignore[valid-type]
    high: Q("dimensionless") = 1.0  # type: ignore[valid-type]
    points: int = Field(default=21, ge=4)
    region: dict[str, Span] = {}
    lighting: Lighting = "any"
    margin: float = Field(default=0.3, ge=0, le=1)


def _pct(low: float, high: float) -> Span:
    return Span(low=low, high=high)


DEFAULT_SANITY_CASES = (
    SanityCase(
        name="battery_low_sunlit_charge",
        region={"battery_charge": _pct(0.0, 0.15), "wheel_saturation": _pct(0.0, 0.5)},
        lighting="sunlit",
        expect="charge",
    ),
    SanityCase(
        name="wheels_high_desaturate",
        region={"wheel_saturation": _pct(0.85, 1.0), "battery_charge": _pct(0.5, 1.0)},
        expect="desaturate",
    ),
    SanityCase(
        name="wheels_low_not_desaturate",
        region={"wheel_saturation": _pct(0.0, 0.3), "battery_charge": _pct(0.5, 1.0)},
        forbid="desaturate",
    ),
    SanityCase(
        name="battery_full_not_charge",
        region={"battery_charge": _pct(0.95, 1.0), "wheel_saturation": _pct(0.0, 0.5)},
        forbid="charge",
    ),
)
DEFAULT_MONOTONE = (
    MonotoneCheck(
        name="desaturate_rises_with_wheels",
        action="desaturate",
        sweep="wheel_saturation",
        toward="high",
        region={"battery_charge": _pct(0.6, 1.0)},
    ),
    MonotoneCheck(
        name="charge_rises_as_battery_falls",
        action="charge",
        sweep="battery_charge",
        toward="low",
        region={"wheel_saturation": _pct(0.0, 0.4)},
        lighting="sunlit",
    ),
)


class EngineSurvival(Frozen):
    """Survival episodes on one engine, when they differ from the section's defaults (a slow
    engine flies fewer or shorter episodes).

    Attributes:
        episodes: Seeded episodes (default: ``survival_episodes``).
        duration: [s] Length of each episode (default: ``survival_duration``).
    """

    episodes: int | None = Field(default=None, gt=0)
    duration: Q("time", positive=True) | None = None  # type: ignore[valid-type]


class ValidateSettings(Frozen):
    """Validation by sampling the policy's input space; the gate the bundle stage obeys.

    Attributes:
        grids: 2-D grids to render (default: wheel saturation x battery charge).
        backgrounds_per_cell: Background states averaged in every grid cell.
        background_episodes: Nominal twin rollouts (rule-based policy) backgrounds come from.
        background_duration: [s] Length of each background rollout.
        background_every: Keep one state every this many decision steps.
        sanity_cases: Clear-cut cases (defaults: low battery sunlit -> charge, wheels high ->
            desaturate, wheels low -> not desaturate, battery full -> not charge).
        monotone: Monotone-response checks (defaults: p(desaturate) rises with wheel
            saturation at a healthy battery; p(charge) rises as the battery falls, sunlit).
        min_action_change: Fraction of grid cells whose argmax action must differ from the
            grid's most common action (an always-drift policy scores 0).
        randomized_min_difference: Least mean total-variation distance between the trained
            and the weight-randomised policy's probability maps.
        survival_episodes: Seeded full-length episodes for the survival comparison.
        survival_duration: [s] Length of each survival episode (default: the mission's
            ``episode.duration``).
        survival_margin: Survival-rate shortfall against the rule-based policy that is still
            accepted (0 = the agent must survive at least as often).
        parity_tolerance: Largest accepted probability difference between the exported
            (numpy) and the training policy.
        seed: Seed of every draw (backgrounds, samples, episodes).
        engines: Engines (engine and fidelity) the agent and the baselines fly the survival
            episodes on: ``native_fast``, ``native_high``, ``basilisk`` (``native`` is read
            as ``native_fast``). Each flies the nominal mission; a mission with an
            ``uncertainty:`` section also flies the randomised twin (native fast).
        engine_survival: Per engine (or ``randomised``), its own episode count or length
            (``{basilisk: {episodes: 5, duration: "10 day"}}``).
        randomised_twin: Also fly the survival episodes on the randomised twin (native
            fast, every episode drawing the mission's ``uncertainty:``); a mission without
            that section reports the flight as skipped.
        survival_vs_rule: Where the agent must survive at least as often as the rule-based
            policy (within ``survival_margin``): on ``every_engine`` listed (and the
            randomised twin), or on the ``first_engine`` only (the others are reported, not
            gated).
    """

    grids: tuple[Grid, ...] = Field(default=(Grid(),), min_length=1)
    backgrounds_per_cell: int = Field(default=32, gt=0)
    background_episodes: int = Field(default=4, gt=0)
    background_duration: Q("time", positive=True) = 2 * 86400.0  # type: ignore[valid-type]
    background_every: int = Field(default=6, gt=0)
    sanity_cases: tuple[SanityCase, ...] = DEFAULT_SANITY_CASES
    monotone: tuple[MonotoneCheck, ...] = DEFAULT_MONOTONE
    min_action_change: float = Field(default=0.05, ge=0, le=1)
    randomized_min_difference: float = Field(default=0.1, ge=0, le=1)
    survival_episodes: int = Field(default=20, gt=0)
    survival_duration: Q("time", positive=True) | None = None  # type: ignore[valid-type]
    survival_margin: float = Field(default=0.0, ge=0, le=1)
    parity_tolerance: float = Field(default=1e-4, gt=0)
    seed: int = 0
    engines: tuple[Engine, ...] = Field(default=("native_fast",), min_length=1)
    engine_survival: dict[Engine | Literal["randomised"], EngineSurvival] = {}
    randomised_twin: bool = False
    survival_vs_rule: Literal["every_engine", "first_engine"] = "every_engine"

    @field_validator("engines", mode="before")
    @classmethod
    def _engine_aliases(cls, value):
        if isinstance(value, str):
            value = (value,)
        if isinstance(value, list | tuple):
            value = tuple(ENGINE_ALIASES.get(v, v) if isinstance(v, str) else v for v in value)
            dupes = sorted({v for v in value if value.count(v) > 1})
            if dupes:
                raise ValueError(f"engines listed twice: {dupes}")
        return value

    @model_validator(mode="after")
    def _unique_names(self) -> ValidateSettings:
        for what, items in (
            ("grids", self.grids),
            ("sanity_cases", self.sanity_cases),
            ("monotone", self.monotone),
        ):
            names = [i.name for i in items]
            dupes = sorted({n for n in names if names.count(n) > 1})
            if dupes:
                raise ValueError(f"{what}: names used twice: {dupes}")
        return self
