"""The ``episode:`` and ``reward:`` sections: what one episode is and what the agent is paid.

The exact per-step value of every reward kind is in :mod:`twin.reward`.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field, field_validator, model_validator

from schemas.quantity import Q
from schemas.spacecraft import Range, wheel_fraction_range, wheel_saturation_range
from schemas.specs import Frozen


class InitialConditions(Frozen):
    """Randomised initial conditions at reset (battery charge is under ``battery``).

    Attributes:
        wheel_speed_fraction: Each wheel's speed fraction is drawn from this range.
        max_body_rate: [rad/s] Each body-rate component is drawn from +-this.
        random_attitude: Draw a uniformly random attitude (else the identity).
        random_orbit_phase: Draw the true anomaly uniformly (else the file's value).
        wheels_together: Probability that a reset draws one saturation for every wheel
            instead (see :mod:`twin.starts`; ``train.starts`` sets it for the learner).
        wheels_together_saturation: The range that saturation is drawn from.
    """

    wheel_speed_fraction: Range = Range(low=-0.3, high=0.3)
    max_body_rate: Q("angular_velocity") = 0.001  # type: ignore[valid-type]
    random_attitude: bool = True
    random_orbit_phase: bool = True
    wheels_together: float = Field(default=0.0, ge=0, le=1)
    wheels_together_saturation: Range = Range(low=0.85, high=0.9)

    _inside = field_validator("wheel_speed_fraction")(wheel_fraction_range)
    _saturation = field_validator("wheels_together_saturation")(wheel_saturation_range)


class WheelSpeedRule(Frozen):
    """When a reaction wheel at its speed limit ends the mission.

    A wheel at its limit produces no torque that would spin it faster (the motor's cut-off,
    modelled on every engine), so it can touch the limit and come back. The episode fails
    once a wheel has stayed at or beyond its limit for ``hold`` without a break, timed at the
    engine's failure checks (its integrator ticks).

    Attributes:
        hold: [s] How long a wheel may stay at its limit; ``"0 s"`` (the default) fails the
            episode at the first touch.
    """

    hold: Q("time") = 0.0  # type: ignore[valid-type]

    @field_validator("hold")
    @classmethod
    def _not_negative(cls, v: float) -> float:
        if v < 0.0:
            raise ValueError("hold must not be negative (0 s fails at the first touch)")
        return v


class FailureRule(Frozen):
    """What ends an episode besides an empty battery and a low orbit (a property of the
    spacecraft, declared with the mission).

    Attributes:
        wheel_speed_limit: The reaction-wheel rule.
    """

    wheel_speed_limit: WheelSpeedRule = WheelSpeedRule()


class Episode(Frozen):
    """Episode length and decision cadence.

    Attributes:
        duration: [s] Episode length (six months by default); reaching it is truncation.
        decision_interval: [s] Each macro action is held this long.
        initial: Randomised initial conditions.
        failure: The failure rule (a wheel at its limit fails at once by default).
    """

    duration: Q("time", positive=True) = 182.5 * 86400.0  # type: ignore[valid-type]
    decision_interval: Q("time", positive=True) = 300.0  # type: ignore[valid-type]
    initial: InitialConditions = InitialConditions()
    failure: FailureRule = FailureRule()

    @model_validator(mode="after")
    def _fits(self) -> Episode:
        if self.decision_interval > self.duration:
            raise ValueError("decision_interval is longer than the episode duration")
        return self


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
