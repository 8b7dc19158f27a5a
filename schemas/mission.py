"""The mission file: one YAML per CubeSat, validated into :class:`MissionConfig`.

``MissionConfig`` is the only truth. Every dimensioned value is parsed with its unit and held in
SI; derived values (observation spec, action spec, translator config) are computed properties.
Its sections live beside it: the hardware in :mod:`schemas.spacecraft`, the orbit in
:mod:`schemas.orbit`, the actions in :mod:`schemas.actions`, the episode and reward in
:mod:`schemas.episode`, the observation in :mod:`schemas.features`, the stage settings in
:mod:`schemas.settings`, :mod:`schemas.train_settings` and :mod:`schemas.validate_settings`;
the telemetry map is here.
"""

from __future__ import annotations

import numpy as np
from pydantic import Field, field_validator, model_validator
from pydantic_core import PydanticCustomError

from schemas.actions import ActionConfig
from schemas.episode import Episode, Reward
from schemas.features import FEATURE_SIGNALS, FEATURES, UNITS_SI_LABEL, Observation
from schemas.orbit import Orbit
from schemas.quantity import DIMENSIONS, unit_factor, unit_spellings
from schemas.settings import BundleSettings, DownlinkSettings, TwinSettings
from schemas.spacecraft import (
    Battery,
    Bus,
    Control,
    Disturbances,
    Loads,
    Magnetorquer,
    ReactionWheel,
    SolarPanel,
    Thruster,
)
from schemas.specs import ActionSpec, FeatureComponent, Frozen, ObservationSpec
from schemas.telemetry import TranslatorColumn, TranslatorConfig, parse_signal, signal_dimension
from schemas.train_settings import TrainSettings
from schemas.trust import Trust
from schemas.validate_settings import ValidateSettings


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
    trust: Trust = Trust()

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
        for name in self.trust.actions:
            if name not in action_names:
                yield f"trust.actions.{name}", f"no action {name!r}; have {sorted(action_names)}"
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
                    unit_spellings=unit_spellings(spec.unit, spec.quantity),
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
