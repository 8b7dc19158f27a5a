"""Stage settings that every mission file may tune: twin, train, validate, bundle, downlink.

Each stage receives only its own sub-model. Defaults are sensible for a 3U CubeSat on a
2-core machine; a mission file overrides what it needs.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from typing import Literal

from pydantic import Field, field_validator, model_validator

from schemas.packet import PacketConfig
from schemas.quantity import Q
from schemas.spacecraft import Range, charge_range, wheel_fraction_range
from schemas.specs import Frozen


class TwinSettings(Frozen):
    """How the digital twin is simulated.

    Attributes:
        engine: ``native`` (fast numpy twin) or ``basilisk`` (optional extra).
        fidelity: ``fast`` (default: reduced-order attitude, slew at rate then hold) or
            ``high`` (MRP feedback control integrated at ``high_fidelity_step``).
        integrator_step: [s] Substep of the fast fidelity's attitude, momentum and power loop.
        eclipse_step: [s] Sampling step of the shadow for power and eclipse timing.
        high_fidelity_step: [s] RK4 step of the high fidelity's attitude loop.
        random_start: Start episodes shorter than ``episode.duration`` at a random time within
            it (so training episodes see every season).
    """

    engine: Literal["native", "basilisk"] = "native"
    fidelity: Literal["fast", "high"] = "fast"
    integrator_step: Q("time", positive=True) = 60.0  # type: ignore[valid-type]
    eclipse_step: Q("time", positive=True) = 10.0  # type: ignore[valid-type]
    high_fidelity_step: Q("time", positive=True) = 1.0  # type: ignore[valid-type]
    random_start: bool = True


class TrainingStarts(Frozen):
    """Where training episodes begin ("exploring starts"), when not where the mission's do.

    The held-out checkpoint evaluation and the validate stage keep the mission's own
    ``battery.initial_charge`` and ``episode.initial``; only the learner's episodes start here.
    Starting across the whole range the validate stage samples (an empty battery, wheels near
    their limit) lets the agent learn what to do there instead of extrapolating.

    Attributes:
        battery_charge: Charge fraction at reset (default: ``battery.initial_charge``).
        wheel_speed_fraction: Each wheel's speed fraction at reset (default:
            ``episode.initial.wheel_speed_fraction``).
        max_body_rate: [rad/s] Each body-rate component at reset is drawn from +-this (default:
            ``episode.initial.max_body_rate``). A tumbling start keeps the agent from reading
            a high body rate as "all is well" (it tumbles only while it drifts, and it drifts
            when healthy).
    """

    battery_charge: Range | None = None
    wheel_speed_fraction: Range | None = None
    max_body_rate: Q("angular_velocity") | None = None  # type: ignore[valid-type]

    _charge = field_validator("battery_charge")(charge_range)
    _wheels = field_validator("wheel_speed_fraction")(wheel_fraction_range)


RULE_THRESHOLDS = (
    "battery_low", "charge_until", "wheels_high", "wheels_critical", "desat_until", "battery_critical",
)
"""Thresholds of the twin's rule-based policy (fractions; see ``twin.baselines.RuleBasedPolicy``)."""


class WarmStart(Frozen):
    """Behaviour cloning before PPO ("kickstarting"): the actor first learns a teacher's choices,
    then PPO improves on them under the mission's reward.

    PPO from scratch must discover that the battery and the wheels matter from a reward that
    says so only weakly (the research's agent never did). A warm-started actor reads them from
    its first update; PPO then keeps what pays and changes what does not. The teacher's states
    come from the learner's own episodes (``train.starts``), with a share of random actions so
    that states an imperfect student reaches are labelled too.

    Attributes:
        teacher: ``rule_based``: the twin's rule-based policy.
        thresholds: The teacher's thresholds (names in :data:`RULE_THRESHOLDS`, fractions);
            unset ones keep the baseline's.
        states: Teacher-labelled states to collect.
        explore: Probability that a collection step takes a random action instead of the
            teacher's (the label stays the teacher's).
        epochs: Passes of cross-entropy fitting over the states.
        batch_size: Minibatch size of the fitting.
        learning_rate: Adam learning rate of the fitting.
        critic_updates: PPO updates at the start with the actor frozen, so the critic learns
            the cloned policy's values before its advantages move the actor.
    """

    teacher: Literal["rule_based"] = "rule_based"
    thresholds: dict[str, float] = Field(default_factory=dict)
    states: int = Field(default=200_000, gt=0)
    explore: float = Field(default=0.2, ge=0, lt=1)
    epochs: int = Field(default=10, gt=0)
    batch_size: int = Field(default=1024, gt=0)
    learning_rate: float = Field(default=1e-3, gt=0)
    critic_updates: int = Field(default=10, ge=0)

    @field_validator("thresholds")
    @classmethod
    def _known(cls, value: dict[str, float]) -> dict[str, float]:
        for name, level in value.items():
            if name not in RULE_THRESHOLDS:
                raise ValueError(f"unknown threshold {name!r}; expected one of {', '.join(RULE_THRESHOLDS)}")
            if not 0.0 <= level <= 1.5:
                raise ValueError(f"threshold {name!r} is a fraction; expected 0 .. 1.5, got {level:g}")
        return value


class TrainSettings(Frozen):
    """PPO training (stable-baselines3).

    Attributes:
        timesteps: Total environment steps per seed.
        n_envs: Batched environments in the vector env.
        n_steps: Steps per environment per update.
        batch_size: Minibatch size.
        n_epochs: Optimisation epochs per update.
        learning_rate: Adam learning rate (at the start, with ``lr_schedule: linear``).
        lr_schedule: ``constant``, or ``linear``: the rate falls in a straight line to a tenth
            of ``learning_rate`` at ``timesteps`` (late updates stop undoing a good policy).
        gamma: Discount factor.
        gae_lambda: GAE lambda.
        ent_coef: Entropy bonus.
        clip_range: PPO clip range.
        net_arch: Hidden layer sizes of policy and value networks.
        activation: Hidden activation.
        seeds: One training run per seed.
        episode_duration: [s] Training episodes are cut at this length (random starts).
        starts: Where training episodes begin (see :class:`TrainingStarts`).
        warm_start: Behaviour cloning of a teacher before PPO (see :class:`WarmStart`); its
            result is checkpoint 0, scored like every other.
        checkpoint_every_episodes: Checkpoint cadence, in training episodes summed over all
            envs (``episode_duration / decision_interval`` env steps each), rounded up to whole
            PPO updates. A killed run loses at most this much training.
        eval_episodes: Held-out seeded episodes per checkpoint evaluation.
        eval_duration: [s] Length of those episodes (default: the mission's full episode).
            Shorter is cheaper per checkpoint; the validate stage still scores the chosen
            policy on full-length episodes.
        reward_scale: PPO learns from rewards times this (default: the steps of one training
            episode, so the duration-normalised survival term is worth 1 per step; the value
            net learns poorly from the raw ~1e-4 per-step rewards). Reported returns are raw.
        torch_threads: Torch intra-op threads.
        tensorboard: Also write a TensorBoard log directory.
    """

    timesteps: int = Field(default=2_000_000, gt=0)
    n_envs: int = Field(default=64, gt=0)
    n_steps: int = Field(default=256, gt=0)
    batch_size: int = Field(default=4096, gt=0)
    n_epochs: int = Field(default=5, gt=0)
    learning_rate: float = Field(default=3e-4, gt=0)
    lr_schedule: Literal["constant", "linear"] = "constant"
    gamma: float = Field(default=0.99, gt=0, le=1)
    gae_lambda: float = Field(default=0.95, gt=0, le=1)
    ent_coef: float = Field(default=0.01, ge=0)
    clip_range: float = Field(default=0.2, gt=0)
    net_arch: tuple[int, ...] = (64, 64)
    activation: Literal["tanh", "relu"] = "tanh"
    seeds: tuple[int, ...] = (0,)
    episode_duration: Q("time", positive=True) = 10 * 86400.0  # type: ignore[valid-type]
    starts: TrainingStarts = TrainingStarts()
    warm_start: WarmStart | None = None
    checkpoint_every_episodes: int = Field(default=5, gt=0)
    eval_episodes: int = Field(default=20, gt=0)
    eval_duration: Q("time", positive=True) | None = None  # type: ignore[valid-type]
    reward_scale: float | None = Field(default=None, gt=0)
    torch_threads: int = Field(default=1, gt=0)
    tensorboard: bool = False


OPERATOR_FEATURES = ("wheel_saturation", "battery_charge")
"""Operator-unit features a grid axis, sanity region or monotone sweep may name.

``wheel_saturation`` is the largest wheel speed fraction, in percent of each wheel's maximum
safe speed: every wheel is set to that magnitude (each keeping its background sign).
``wheel_saturation[rw_x]`` sets one named wheel only; the others keep their background value.
``battery_charge`` is the battery charge fraction, in percent.
"""

_OPERATOR_FEATURE = r"^(wheel_saturation(\[[a-z][a-z0-9_]*\])?|battery_charge)$"
Lighting = Literal["sunlit", "eclipse", "any"]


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
        engines: Twin engines to evaluate on.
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
    engines: tuple[Literal["native", "basilisk"], ...] = ("native",)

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


class BundleSettings(Frozen):
    """Flight bundle packaging.

    Attributes:
        archive: Also write a single-file archive of the bundle directory.
        hooks_enabled: Allow signed script-hook updates on orbit.
        health_every_cycles: The onboard serve loop writes a health line every N cycles.
        parity_samples: Observations sampled for the numpy-vs-torch parity check.
        parity_tolerance: Largest allowed difference of any action probability.
    """

    archive: bool = True
    hooks_enabled: bool = False
    health_every_cycles: int = Field(default=100, gt=0)
    parity_samples: int = Field(default=10_000, gt=0)
    parity_tolerance: float = Field(default=1e-5, gt=0)


class DownlinkSettings(Frozen):
    """Downlink packets: sizes, budget, field tiers and the precision of every field.

    Attributes:
        max_packet_bytes: Largest packet (one outbox file), headers and CRC included.
        byte_budget_per_pass: Bytes the radio can send per ground pass.
        pass_interval: [s] Record time between passes (the budget's window).
        apid_base: First APID of the bundle's streams (tiers, then +0x10 events, +0x1F meta).
        zstd_level: zstd compression level.
        prefix_codes: Send the noisy columns with prefix codes trained by the bundle stage
            on a twin rollout (false: plain byte planes and zstd, and no codes trained).
        train_time: [s] Twin time the bundle stage flies the bundle for to train the codes
            (they need weeks to see the classes a column takes).
        time_precision: [s] Quantisation step of the record time.
        probability_precision: Quantisation step of the action probabilities.
        observation_precision: Quantisation step of the normalised observation.
        telemetry_precision: Per quantity (``voltage``, ``angle``...), a step with its unit,
            e.g. ``{voltage: "1 mV"}``; unlisted quantities keep the defaults.
        column_precision: Per telemetry column, a step with a unit, e.g.
            ``{EPS_BATT_V: "0.5 mV"}``; overrides ``telemetry_precision``.
        tiers: Tier of each field group: ``decision`` (must be 0), ``observation``,
            ``telemetry``. Lower tiers (larger numbers) are thinned first.
        field_tiers: Per field (``tlm.EPS_BATT_V``), a tier overriding its group's.
    """

    max_packet_bytes: int = Field(default=1024, ge=256, le=65542)
    byte_budget_per_pass: int = Field(default=200_000, gt=0)
    pass_interval: Q("time", positive=True) = 6 * 3600.0  # type: ignore[valid-type]
    apid_base: int = Field(default=0x100, ge=0, le=0x7E0)
    zstd_level: int = Field(default=3, ge=1, le=22)
    prefix_codes: bool = True
    train_time: Q("time", positive=True) = 56 * 86400.0  # type: ignore[valid-type]
    time_precision: Q("time", positive=True) = 1e-3  # type: ignore[valid-type]
    probability_precision: float = Field(default=1e-4, gt=0)
    observation_precision: float = Field(default=1e-4, gt=0)
    telemetry_precision: dict[str, str | float] = {}
    column_precision: dict[str, str | float] = {}
    tiers: dict[Literal["decision", "observation", "telemetry"], int] = {
        "decision": 0,
        "observation": 1,
        "telemetry": 2,
    }
    field_tiers: dict[str, int] = {}

    @field_validator("telemetry_precision")
    @classmethod
    def _quantities(cls, v: dict[str, str | float]) -> dict[str, str | float]:
        from schemas.quantity import DIMENSIONS, parse_quantity

        for quantity, step in v.items():
            if quantity not in DIMENSIONS:
                raise ValueError(f"unknown quantity {quantity!r}; known: {', '.join(DIMENSIONS)}")
            if parse_quantity(step, quantity) <= 0:
                raise ValueError(f"{quantity}: the step must be positive, got {step!r}")
        return v

    def packet_config(self, columns: Mapping[str, tuple[str, str]] | None = None) -> PacketConfig:
        """The unit-free settings the onboard encoder reads.

        Args:
            columns: Telemetry column -> (quantity, unit), to resolve ``column_precision``
                into each column's own unit.

        Raises:
            UnitError: a precision has the wrong dimension or no unit.
            ConfigError: ``column_precision`` names an unknown column.
        """
        from schemas.errors import ConfigError, Problem
        from schemas.packet import DEFAULT_TELEMETRY_STEP_SI
        from schemas.quantity import parse_quantity, unit_factor

        steps = dict(DEFAULT_TELEMETRY_STEP_SI)
        steps.update({q: parse_quantity(s, q) for q, s in self.telemetry_precision.items()})
        column_step: dict[str, float] = {}
        columns = columns or {}
        for column, step in self.column_precision.items():
            if column not in columns:
                raise ConfigError(
                    [Problem("mission", f"downlink.column_precision.{column}",
                             f"no telemetry column {column!r}; have {sorted(columns)}")]
                )
            quantity, unit = columns[column]
            column_step[column] = parse_quantity(step, quantity) / unit_factor(unit, quantity)
        return PacketConfig(
            max_packet_bytes=self.max_packet_bytes,
            byte_budget_per_pass=self.byte_budget_per_pass,
            pass_interval_s=self.pass_interval,
            apid_base=self.apid_base,
            zstd_level=self.zstd_level,
            prefix_codes=self.prefix_codes,
            time_step_s=self.time_precision,
            probability_step=self.probability_precision,
            observation_step=self.observation_precision,
            telemetry_step_si=steps,
            column_step=column_step,
            tiers=dict(self.tiers),
            field_tiers=dict(self.field_tiers),
        )
