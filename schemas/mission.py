"""The mission file: one YAML per CubeSat, validated into :class:`MissionConfig`.

``MissionConfig`` is the only truth. Every dimensioned value is parsed with its unit and held in
SI; derived values (observation spec, action spec, translator config) are computed properties.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from pydantic import Field, field_validator, model_validator
from pydantic_core import PydanticCustomError

from schemas.orbit import Orbit
from schemas.quantity import DIMENSIONS, Q, parse_quantity, unit_factor
from schemas.settings import (
    BundleSettings,
    DownlinkSettings,
    TrainSettings,
    TwinSettings,
    ValidateSettings,
)
from schemas.spacecraft import (
    Battery,
    Bus,
    Control,
    Disturbances,
    Loads,
    Magnetorquer,
    Range,
    ReactionWheel,
    SolarPanel,
    Thruster,
    wheel_fraction_range,
)
from schemas.specs import (
    ActionSpec,
    ActionSpecItem,
    Authority,
    FeatureComponent,
    Frozen,
    ObservationSpec,
)
from schemas.telemetry import TranslatorColumn, TranslatorConfig, parse_signal, signal_dimension

ActionKind = Literal["drift", "charge", "desaturate", "payload"]
Pointing = Literal["sun", "nadir", "inertial"]

#: Default operator instructions per action kind (Table 2 of the LIME paper).
DEFAULT_INSTRUCTIONS: dict[str, tuple[str, ...]] = {
    "drift": ("task queue <- empty",),
    "charge": (
        "omega <- chosen rotation rate",
        "sigma_BN <- determine(current attitude)",
        "s_hat_B <- determine(solar angle using sun sensor)",
        "slew(sigma_BN -> s_hat_B) at omega",
    ),
    "desaturate": (
        "omega <- chosen rotation rate",
        "d_hat_B <- chosen desaturation attitude",
        "sigma_BN <- determine(current attitude)",
        "slew(sigma_BN -> d_hat_B) at omega",
        "unload reaction wheel momentum using the magnetorquers",
    ),
    "payload": (
        "omega <- chosen rotation rate",
        "sigma_BN <- determine(current attitude)",
        "slew(sigma_BN -> nadir) at omega",
        "start payload task",
    ),
}
DEFAULT_DESCRIPTIONS: dict[str, str] = {
    "drift": "Satellite cancels any queued tasks; flight software off, body and wheels drift.",
    "charge": "Slews the solar panels toward the Sun to maximise charging.",
    "desaturate": "Slews to the desaturation attitude and unloads wheel momentum.",
    "payload": "Points the payload at nadir and runs it.",
}
DEFAULT_POINTING: dict[str, Pointing | None] = {
    "drift": None,
    "charge": "sun",
    "desaturate": "sun",
    "payload": "nadir",
}


class ActionConfig(Frozen):
    """A macro action the agent may choose.

    Attributes:
        name: Unique action name.
        kind: Flight-software behaviour: drift, charge, desaturate, payload.
        description: One line for operators (default by kind).
        instructions: Operator instructions (default by kind, from the LIME paper's Table 2).
        authority: ``recommend`` (default: a human approves) or ``autonomous``.
        pointing: Attitude held during the action (default by kind).
        panel: Solar panel whose normal points at the Sun (default: the largest panel).
        slew_rate: [rad/s] Slew rate limit (default: ``control.max_slew_rate``).
    """

    name: str = Field(pattern=r"^[a-z][a-z0-9_]*$")
    kind: ActionKind
    description: str = ""
    instructions: tuple[str, ...] = ()
    authority: Authority = "recommend"
    pointing: Pointing | None = None
    panel: str | None = None
    slew_rate: Q("angular_velocity", positive=True) | None = None  # type: ignore[valid-type]

    @property
    def resolved_pointing(self) -> Pointing | None:
        return self.pointing if self.pointing is not None else DEFAULT_POINTING[self.kind]

    def spec(self) -> ActionSpecItem:
        return ActionSpecItem(
            name=self.name,
            kind=self.kind,
            description=self.description or DEFAULT_DESCRIPTIONS[self.kind],
            instructions=self.instructions or DEFAULT_INSTRUCTIONS[self.kind],
            authority=self.authority,
        )


class InitialConditions(Frozen):
    """Randomised initial conditions at reset (battery charge is under ``battery``).

    Attributes:
        wheel_speed_fraction: Each wheel's speed fraction is drawn from this range.
        max_body_rate: [rad/s] Each body-rate component is drawn from +-this.
        random_attitude: Draw a uniformly random attitude (else the identity).
        random_orbit_phase: Draw the true anomaly uniformly (else the file's value).
    """

    wheel_speed_fraction: Range = Range(low=-0.3, high=0.3)
    max_body_rate: Q("angular_velocity") = 0.001  # type: ignore[valid-type]
    random_attitude: bool = True
    random_orbit_phase: bool = True

    _inside = field_validator("wheel_speed_fraction")(wheel_fraction_range)


class Episode(Frozen):
    """Episode length and decision cadence.

    Attributes:
        duration: [s] Episode length (six months by default); reaching it is truncation.
        decision_interval: [s] Each macro action is held this long.
        initial: Randomised initial conditions.
    """

    duration: Q("time", positive=True) = 182.5 * 86400.0  # type: ignore[valid-type]
    decision_interval: Q("time", positive=True) = 300.0  # type: ignore[valid-type]
    initial: InitialConditions = InitialConditions()

    @model_validator(mode="after")
    def _fits(self) -> Episode:
        if self.decision_interval > self.duration:
            raise ValueError("decision_interval is longer than the episode duration")
        return self


#: Observation features the twin can emit: name -> (components, dimension, default scale [SI]).
#: A component count of 0 means one per reaction wheel.
FEATURES: dict[str, tuple[int, str, float]] = {
    "BN": (9, "dimensionless", 1.0),
    "sigma_BN": (3, "dimensionless", 1.0),
    "omega_BN_B": (3, "angular_velocity", 0.01),
    "r_BN_N": (3, "length", 7.0e6),
    "v_BN_N": (3, "velocity", 8.0e3),
    "battery_charge_fraction": (1, "dimensionless", 1.0),
    "wheel_speed_fraction": (0, "dimensionless", 1.0),
    "sun_B": (3, "dimensionless", 1.0),
    "eclipse": (1, "dimensionless", 1.0),
    "orbit_phase": (2, "dimensionless", 1.0),
}
#: Telemetry signals a feature is derived from (any one of the alternatives suffices).
FEATURE_SIGNALS: dict[str, tuple[tuple[str, ...], ...]] = {
    "BN": (("attitude_rpy",), ("sigma_BN",)),
    "sigma_BN": (("attitude_rpy",), ("sigma_BN",)),
    "omega_BN_B": (("omega_BN_B",),),
    "r_BN_N": (("r_BN_N",),),
    "v_BN_N": (("v_BN_N",),),
    "battery_charge_fraction": (
        ("battery_voltage", "battery_current", "battery_current_direction"),
        ("battery_charge",),
    ),
    "wheel_speed_fraction": (("wheel_speed",),),
    "sun_B": (("sun_B",),),
    "eclipse": (("eclipse",),),
    "orbit_phase": (("r_BN_N", "v_BN_N"),),
}
UNITS_SI_LABEL = {name: ("" if d.si == "dimensionless" else d.si) for name, d in DIMENSIONS.items()}


class FeatureConfig(Frozen):
    """One observation feature.

    Attributes:
        name: A key of :data:`FEATURES`.
        scale: [SI unit of the feature] Normalisation scale (default per feature).
    """

    name: str
    scale: float

    @model_validator(mode="before")
    @classmethod
    def _parse(cls, data: Any) -> Any:
        if isinstance(data, str):
            data = {"name": data}
        if not isinstance(data, dict):
            return data
        name = data.get("name")
        if name not in FEATURES:
            import difflib

            close = difflib.get_close_matches(str(name), list(FEATURES), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise PydanticCustomError(
                "feature",
                f"unknown observation feature {name!r}{hint}; known: {', '.join(FEATURES)}",
            )
        _, dimension, default = FEATURES[name]
        raw = data.get("scale")
        scale = default if raw is None else parse_quantity(raw, dimension)
        if scale <= 0:
            raise PydanticCustomError("feature", f"scale must be positive, got {raw!r}")
        return {**data, "scale": scale}


DEFAULT_FEATURES = (
    "sigma_BN",
    "omega_BN_B",
    "r_BN_N",
    "v_BN_N",
    "battery_charge_fraction",
    "wheel_speed_fraction",
)


class Observation(Frozen):
    """The observation the agent sees (default: the LIME paper's Table 1, with sigma_BN)."""

    features: tuple[FeatureConfig, ...] = tuple(FeatureConfig(name=n) for n in DEFAULT_FEATURES)


RewardKind = Literal[
    "survival",
    "failure",
    "mode_time",
    "battery_low",
    "wheel_high",
    "momentum_high",
    "intervention",
    "magnetorquer_energy",
    "action_change",
]


class RewardTerm(Frozen):
    """One weighted reward term (see the twin env's docstring for exact definitions).

    Attributes:
        kind: survival (fraction of the episode survived per step), failure (once, on failure),
            mode_time (fraction of the episode spent in ``action``), battery_low (per step,
            how far the charge is below ``threshold``), wheel_high (per step, how far the
            largest wheel fraction is above ``threshold``), momentum_high (per step, how far the
            total angular momentum, body and wheels, is above ``threshold`` of the smallest
            wheel's capacity: what the wheels must hold once control resumes, so a drift that
            tumbles up momentum counts too), intervention (per step in any action
            but drift), magnetorquer_energy (per joule), action_change (per switch).
        weight: Multiplier.
        action: For mode_time: the action whose time is rewarded.
        threshold: For battery_low and wheel_high: the margin, as a fraction.
        battery_above: For intervention and mode_time: count only steps that begin with the
            battery charge fraction above this (with ``wheels_below``: a healthy spacecraft,
            where an operator would leave it alone).
        wheels_below: For intervention and mode_time: count only steps that begin with every
            wheel's speed fraction below this.
    """

    kind: RewardKind
    weight: float
    action: str | None = None
    threshold: float | None = Field(default=None, ge=0, le=1)
    battery_above: float | None = Field(default=None, ge=0, le=1)
    wheels_below: float | None = Field(default=None, ge=0, le=1)

    @model_validator(mode="after")
    def _params(self) -> RewardTerm:
        if self.kind == "mode_time" and self.action is None:
            raise ValueError("a mode_time term needs the action whose time it rewards")
        if self.kind in ("battery_low", "wheel_high", "momentum_high") and self.threshold is None:
            raise ValueError(f"a {self.kind} term needs a threshold (a fraction like 0.3)")
        if self.kind not in ("intervention", "mode_time") and (
            self.battery_above is not None or self.wheels_below is not None
        ):
            raise ValueError(
                f"battery_above and wheels_below condition intervention and mode_time terms only, "
                f"not {self.kind}"
            )
        return self

    @property
    def conditioned(self) -> bool:
        """Whether the term counts only on steps that begin in a healthy state."""
        return self.battery_above is not None or self.wheels_below is not None


class Reward(Frozen):
    """The reward, as weighted terms, with the reason for the design.

    Attributes:
        terms: Weighted terms, summed each step.
        rationale: Why these terms and weights (kept with the mission for reviewers).
    """

    terms: tuple[RewardTerm, ...] = (
        RewardTerm(kind="survival", weight=1.0),
        RewardTerm(kind="failure", weight=-2.0),
    )
    rationale: str = ""


class TelemetryColumn(Frozen):
    """One telemetry column of the bus computer's records.

    Attributes:
        quantity: Dimension of what the column carries (``angular_velocity``, ``voltage``...).
        unit: Unit the column is written in (``rpm``, ``mV``...), checked against ``quantity``.
        feeds: Translator signal it carries, e.g. ``wheel_speed[0]`` or ``battery_voltage``.
        valid_range: Plausible range in ``unit``; a value outside it refuses the record.
    """

    quantity: str
    unit: str = ""
    feeds: str
    valid_range: tuple[float, float] | None = None

    @field_validator("quantity")
    @classmethod
    def _known(cls, v: str) -> str:
        if v not in DIMENSIONS:
            import difflib

            close = difflib.get_close_matches(v, list(DIMENSIONS), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ValueError(f"unknown quantity {v!r}{hint}; known: {', '.join(DIMENSIONS)}")
        return v

    @model_validator(mode="after")
    def _unit_matches(self) -> TelemetryColumn:
        from schemas.errors import UnitError

        try:
            unit_factor(self.unit, self.quantity)
        except UnitError as exc:
            raise PydanticCustomError(
                "telemetry_unit",
                f"unit {self.unit!r} is incompatible with quantity {self.quantity!r}: {exc}",
            ) from exc
        if self.valid_range is not None and self.valid_range[0] > self.valid_range[1]:
            raise ValueError(f"valid_range low > high: {list(self.valid_range)}")
        return self


class Telemetry(Frozen):
    """The telemetry map: column name -> quantity, unit, and the signal it feeds.

    Attributes:
        columns: One entry per column the bus computer reports.
    """

    columns: dict[str, TelemetryColumn]


class MissionConfig(Frozen):
    """One CubeSat mission: hardware, orbit, actions, episode, reward, telemetry, stages."""

    name: str = Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")
    description: str = ""
    spacecraft: Bus
    solar_panels: tuple[SolarPanel, ...] = Field(min_length=1)
    reaction_wheels: tuple[ReactionWheel, ...] = Field(min_length=1)
    magnetorquers: tuple[Magnetorquer, ...] = ()
    thrusters: tuple[Thruster, ...] = ()
    battery: Battery
    loads: Loads = Loads()
    orbit: Orbit
    disturbances: Disturbances = Disturbances()
    control: Control = Control()
    actions: tuple[ActionConfig, ...] = Field(min_length=1)
    episode: Episode = Episode()
    observation: Observation = Observation()
    reward: Reward = Reward()
    telemetry: Telemetry
    twin: TwinSettings = TwinSettings()
    train: TrainSettings = TrainSettings()
    validate_: ValidateSettings = Field(default=ValidateSettings(), alias="validate")
    bundle: BundleSettings = BundleSettings()
    downlink: DownlinkSettings = DownlinkSettings()

    model_config = {**Frozen.model_config, "populate_by_name": True}

    @model_validator(mode="after")
    def _consistent(self) -> MissionConfig:
        problems = list(self._problems())
        if problems:
            text = "; ".join(f"{path}: {msg}" for path, msg in problems)
            raise PydanticCustomError("mission", text, {"problems": problems})
        return self

    def _problems(self):  # noqa: C901 - one flat list of cross-field checks reads best
        names = [w.name for w in self.reaction_wheels]
        for group, items in (
            ("reaction_wheels", self.reaction_wheels),
            ("solar_panels", self.solar_panels),
            ("magnetorquers", self.magnetorquers),
            ("actions", self.actions),
        ):
            seen: set[str] = set()
            for i, item in enumerate(items):
                if item.name in seen:
                    yield f"{group}[{i}].name", f"name {item.name!r} is used twice"
                seen.add(item.name)
        axes = np.array([w.axis_B for w in self.reaction_wheels])
        rank = int(np.linalg.matrix_rank(axes, tol=1e-6))
        if rank < 3:
            yield (
                "reaction_wheels",
                f"the wheels cannot control all three axes: their spin axes span only {rank} "
                f"dimension(s) ({len(names)} wheel(s)); add a wheel or tilt the axes",
            )
        kinds = {a.kind for a in self.actions}
        if "desaturate" in kinds and not self.magnetorquers and not self.thrusters:
            yield "actions", "a desaturate action needs magnetorquers or thrusters to dump momentum"
        if self.magnetorquers:
            rods = np.array([m.axis_B for m in self.magnetorquers])
            if int(np.linalg.matrix_rank(rods, tol=1e-6)) < 3:
                yield "magnetorquers", "the rods' axes must span all three body axes"
        panels = {p.name for p in self.solar_panels}
        for i, action in enumerate(self.actions):
            if action.panel is not None and action.panel not in panels:
                yield f"actions[{i}].panel", f"no solar panel {action.panel!r}; have {sorted(panels)}"
        action_names = {a.name for a in self.actions}
        for i, term in enumerate(self.reward.terms):
            if term.action is not None and term.action not in action_names:
                yield (
                    f"reward.terms[{i}].action",
                    f"no action {term.action!r}; have {sorted(action_names)}",
                )
        yield from self._telemetry_problems()

    def _telemetry_problems(self):
        n_wheels = len(self.reaction_wheels)
        fed: dict[str, str] = {}
        for column, spec in self.telemetry.columns.items():
            where = f"telemetry.columns.{column}"
            try:
                signal, index = parse_signal(spec.feeds, n_wheels)
            except ValueError as exc:
                yield f"{where}.feeds", str(exc)
                continue
            if signal_dimension(signal) != spec.quantity:
                yield (
                    f"{where}.quantity",
                    f"signal {spec.feeds!r} carries {signal_dimension(signal)}, "
                    f"but the column says {spec.quantity!r}",
                )
            key = spec.feeds.replace(" ", "")
            if key in fed:
                yield (
                    f"{where}.feeds",
                    f"signal {key!r} is fed twice, by columns {fed[key]!r} and {column!r}",
                )
            fed[key] = column
        have = {k.split("[")[0] for k in fed}
        for feature in self.observation.features:
            options = FEATURE_SIGNALS[feature.name]
            if not any(all(s in have for s in option) for option in options):
                need = " or ".join("+".join(o) for o in options)
                yield "telemetry.columns", f"feature {feature.name!r} needs telemetry for {need}"
            for option in options:
                if all(s in have for s in option):
                    for s in option:
                        missing = self._missing_components(s, fed, n_wheels)
                        if missing:
                            yield "telemetry.columns", f"no column feeds {', '.join(missing)}"
                    break

    @staticmethod
    def _missing_components(signal: str, fed: dict[str, str], n_wheels: int) -> list[str]:
        from schemas.telemetry import SIGNALS

        count = SIGNALS[signal][1] or n_wheels
        if count == 1:
            return [] if signal in fed else [signal]
        return [f"{signal}[{i}]" for i in range(count) if f"{signal}[{i}]" not in fed]

    @property
    def validate_settings(self) -> ValidateSettings:
        """The ``validate`` section (the attribute name ``validate`` belongs to pydantic)."""
        return self.validate_

    @property
    def observation_spec(self) -> ObservationSpec:
        """The named, ordered observation vector with units and scales."""
        comps: list[FeatureComponent] = []
        for feature in self.observation.features:
            count, dimension, _ = FEATURES[feature.name]
            count = count or len(self.reaction_wheels)
            unit = UNITS_SI_LABEL[dimension]
            for i in range(count):
                name = feature.name if count == 1 else f"{feature.name}[{i}]"
                comps.append(
                    FeatureComponent(name=name, feature=feature.name, unit=unit, scale=feature.scale)
                )
        return ObservationSpec(components=tuple(comps))

    @property
    def action_spec(self) -> ActionSpec:
        """The ordered macro actions with operator instructions and authority."""
        return ActionSpec(actions=tuple(a.spec() for a in self.actions))

    @property
    def translator_config(self) -> TranslatorConfig:
        """The onboard translator's config, with every column's unit resolved to an SI factor."""
        columns = []
        for column, spec in self.telemetry.columns.items():
            factor = unit_factor(spec.unit, spec.quantity)
            lo, hi = spec.valid_range if spec.valid_range is not None else (None, None)
            columns.append(
                TranslatorColumn(
                    column=column,
                    signal=spec.feeds.replace(" ", ""),
                    unit=spec.unit,
                    si_factor=factor,
                    valid_min=None if lo is None else lo * factor,
                    valid_max=None if hi is None else hi * factor,
                )
            )
        return TranslatorConfig(
            columns=tuple(columns),
            n_wheels=len(self.reaction_wheels),
            wheel_max_speed_rad_s=tuple(w.max_speed for w in self.reaction_wheels),
            battery_capacity_J=self.battery.capacity,
            battery_soc=self.battery.soc_curve,
            battery_ocv_V=self.battery.ocv_curve,
            battery_internal_resistance_ohm=self.battery.internal_resistance,
        )
