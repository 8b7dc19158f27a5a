"""The mission file: one YAML per CubeSat, validated into :class:`MissionConfig`.

``MissionConfig`` is the only truth. Every dimensioned value is parsed with its unit and held in
SI; derived values (observation spec, action spec, translator config) are computed properties.
Its sections live beside it: the hardware in :mod:`schemas.spacecraft`, the orbit in
:mod:`schemas.orbit`, the actions in :mod:`schemas.actions`, the episode and reward in
:mod:`schemas.episode`, the observation in :mod:`schemas.features`, the stage settings in
:mod:`schemas.settings`, :mod:`schemas.train_settings` and :mod:`schemas.validate_settings`;
the telemetry map in :mod:`schemas.conversions`.
"""

from __future__ import annotations

import numpy as np
from pydantic import Field, PrivateAttr, model_serializer, model_validator
from pydantic_core import PydanticCustomError

from schemas.actions import ActionConfig, mask_problems
from schemas.conversions import Telemetry
from schemas.episode import Episode, Reward
from schemas.features import FEATURES, UNITS_SI_LABEL, Observation
from schemas.orbit import Orbit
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
from schemas.telemetry import TranslatorConfig
from schemas.train_settings import TrainSettings
from schemas.trust import Trust
from schemas.tune_settings import TuneSettings
from schemas.uncertainty import UncertaintyConfig
from schemas.validate_settings import ValidateSettings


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
    uncertainty: UncertaintyConfig = UncertaintyConfig()
    # Read by `pipeline tune` only; left out of dumps so no stage's cache key depends on it.
    tune: TuneSettings = Field(default=TuneSettings(), exclude=True)

    model_config = {**Frozen.model_config, "populate_by_name": True}
    _train_derived: dict[str, str] = PrivateAttr(default_factory=dict)
    _reward_derived: list[str] = PrivateAttr(default_factory=list)

    @model_validator(mode="after")
    def _consistent(self) -> MissionConfig:
        problems = list(self._problems())
        if problems:
            text = "; ".join(f"{path}: {msg}" for path, msg in problems)
            raise PydanticCustomError("mission", text, {"problems": problems})
        from schemas.derived_reward import resolve_reward
        from schemas.derived_train import resolve_train

        # the reward and train defaults that depend on the mission, derived once it is known
        reward, self._reward_derived = resolve_reward(self)
        object.__setattr__(self, "reward", reward)
        train, self._train_derived = resolve_train(self)
        object.__setattr__(self, "train", train)
        return self

    @property
    def train_derived(self) -> dict[str, str]:
        """``{train field: rule}`` for the train settings derived from the mission
        (:mod:`schemas.derived_train`), empty when the file set them all."""
        return dict(self._train_derived)

    @property
    def reward_derived(self) -> list[str]:
        """The derived reward's terms in words (:mod:`schemas.derived_reward`), empty when the
        file wrote its own ``reward:``."""
        return list(self._reward_derived)

    @model_serializer(mode="wrap")
    def _drop_empty_uncertainty(self, handler):
        # an empty section is left out: dumps (cache keys, run records) read as before it existed
        data = handler(self)
        if isinstance(data, dict) and self.uncertainty.empty:
            data.pop("uncertainty", None)
        return data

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
        yield from mask_problems(self.actions, {f.name for f in self.observation.features})
        yield from self._telemetry_problems()
        if not self.uncertainty.empty:
            from schemas.uncertainty import uncertainty_problems

            yield from uncertainty_problems(self)

    def _telemetry_problems(self):
        from schemas.telemetry_resolution import telemetry_problems

        yield from telemetry_problems(self)

    @property
    def validate_settings(self) -> ValidateSettings:
        """The ``validate`` section (the attribute name ``validate`` belongs to pydantic), its
        default sanity cases' wheel bounds derived from the wheels (:mod:`schemas.derived_cases`)."""
        from schemas.derived_cases import derived_validate

        return derived_validate(self)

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
        """The onboard translator's config, every unit and conversion resolved to plain numbers
        (:func:`schemas.telemetry_resolution.translator_config`)."""
        from schemas.telemetry_resolution import translator_config

        return translator_config(self)
