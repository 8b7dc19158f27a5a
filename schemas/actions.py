"""The ``actions:`` section: the macro actions an agent may choose, with their defaults by kind.

Each action has a kind (the flight-software behaviour the twin simulates), the attitude it
holds, and what an operator sees: a description, the instructions to follow and the authority
level. Unset fields take the defaults of the action's kind.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from schemas.bundle import ActionMask, Condition
from schemas.quantity import Q
from schemas.specs import ActionSpecItem, Authority, Frozen, ObservationSpec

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


class PayloadMargin(Frozen):
    """When the rule-based policy (the baseline and the warm start's teacher) runs a payload
    action; otherwise it drifts. The agent itself is free: its reward and the gate judge it.

    Attributes:
        min_battery: Run only with the battery above this charge fraction.
        in_eclipse: ``reserve`` (the default) runs in eclipse only while the energy for the
            orbit's longest eclipse at the payload mode's draw stays above ``min_battery``;
            ``never`` runs sunlit only; ``always`` ignores the shadow.
    """

    min_battery: float = Field(default=0.6, ge=0, le=1)
    in_eclipse: Literal["reserve", "never", "always"] = "reserve"


class Requires(Frozen):
    """Preconditions of an action, read from the observation (so the onboard runtime applies
    the same mask): while one fails, the action is masked. ``maskable_ppo`` never samples a
    masked action in training; every algorithm's bundle (and the validate stage) gives it
    probability 0.

    Attributes:
        min_battery: Only with ``battery_charge_fraction`` at least this.
        max_wheels: Only with every ``|wheel_speed_fraction|`` at most this.
        sunlit: Only in sunlight (the ``eclipse`` feature below 0.5, or without it a
            ``sun_B`` of length above 0.5: the sun sensor reads zero in umbra).
    """

    min_battery: float | None = Field(default=None, ge=0, le=1)
    max_wheels: float | None = Field(default=None, gt=0, le=1.5)
    sunlit: bool = False

    @property
    def empty(self) -> bool:
        return self.min_battery is None and self.max_wheels is None and not self.sunlit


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
        margin: Payload actions only: when the rule-based policy may run it (defaults of
            :class:`PayloadMargin`).
        requires: Preconditions on the observation; the action is masked while one fails
            (see :class:`Requires`).
    """

    name: str = Field(pattern=r"^[a-z][a-z0-9_]*$")
    kind: ActionKind
    description: str = ""
    instructions: tuple[str, ...] = ()
    authority: Authority = "recommend"
    pointing: Pointing | None = None
    panel: str | None = None
    slew_rate: Q("angular_velocity", positive=True) | None = None  # type: ignore[valid-type]
    margin: PayloadMargin | None = None
    requires: Requires | None = None

    @model_validator(mode="after")
    def _margin_for_payloads(self) -> ActionConfig:
        if self.margin is not None and self.kind != "payload":
            raise ValueError(f"margin applies to payload actions; {self.name!r} is a {self.kind}")
        return self

    @property
    def resolved_margin(self) -> PayloadMargin:
        return self.margin if self.margin is not None else PayloadMargin()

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


def mask_problems(actions: tuple[ActionConfig, ...], features: set[str]):
    """``(path, message)`` for preconditions the observation cannot evaluate, and for a set of
    actions that could all be masked at once (one action must stay free of ``requires``)."""
    needs = {"min_battery": "battery_charge_fraction", "max_wheels": "wheel_speed_fraction"}
    for i, action in enumerate(actions):
        if action.requires is None:
            continue
        for field, feature in needs.items():
            if getattr(action.requires, field) is not None and feature not in features:
                yield (f"actions[{i}].requires.{field}",
                       f"needs the observation feature {feature}; add it to observation.features")
        if action.requires.sunlit and not {"eclipse", "sun_B"} & features:
            yield (f"actions[{i}].requires.sunlit",
                   "needs the observation feature eclipse or sun_B; add one to "
                   "observation.features")
    if all(a.requires is not None and not a.requires.empty for a in actions):
        yield "actions", "every action has requires: leave one free so an action is always allowed"


def sunlit_condition(obs_spec: ObservationSpec) -> Condition:
    """"Sunlit" on the observation: ``eclipse`` below 0.5, or a sun sensor ``sun_B`` of length
    above 0.5 (it reads zero in umbra)."""
    features = {c.feature for c in obs_spec.components}
    if "eclipse" in features:
        i = obs_spec.index("eclipse")
        return Condition(components=("eclipse",), high=0.5 / obs_spec.components[i].scale)
    if "sun_B" in features:
        comps = [c for c in obs_spec.components if c.feature == "sun_B"]
        return Condition(components=tuple(c.name for c in comps), measure="norm",
                         low=0.5 / comps[0].scale)
    raise ValueError("sunlit needs the observation feature eclipse or sun_B")


def action_masks(actions: tuple[ActionConfig, ...], obs_spec: ObservationSpec) -> tuple[ActionMask, ...]:
    """The ``requires`` of ``actions`` as :class:`~schemas.bundle.ActionMask` rows on the
    normalised observation ``obs_spec`` describes (bounds divided by each component's scale)."""
    out = []
    for action in actions:
        r = action.requires
        if r is None or r.empty:
            continue
        conds, said = [], []
        if r.min_battery is not None:
            i = obs_spec.index("battery_charge_fraction")
            conds.append(Condition(components=("battery_charge_fraction",),
                                   low=r.min_battery / obs_spec.components[i].scale))
            said.append(f"battery >= {r.min_battery:g}")
        if r.max_wheels is not None:
            comps = [c for c in obs_spec.components if c.feature == "wheel_speed_fraction"]
            conds.append(Condition(components=tuple(c.name for c in comps), measure="max_abs",
                                   high=r.max_wheels / comps[0].scale))
            said.append(f"every wheel <= {r.max_wheels:g} of its limit")
        if r.sunlit:
            conds.append(sunlit_condition(obs_spec))
            said.append("sunlit")
        out.append(ActionMask(action=action.name, conditions=tuple(conds),
                              requires=", ".join(said)))
    return tuple(out)
