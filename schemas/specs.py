"""Observation and action specs: the contract between twin, policy, bundle and translator.

These models are unit-free (values are SI floats, units are strings) so the onboard runtime can
use them with pydantic alone. Nothing is addressed by a bare index: every observation component
has a name such as ``omega_BN_B[2]``.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

Authority = Literal["recommend", "autonomous"]


class Frozen(BaseModel):
    """Base for every schema model: unknown keys are errors, instances are immutable."""

    model_config = ConfigDict(extra="forbid", frozen=True)


class FeatureComponent(Frozen):
    """One scalar entry of the observation vector.

    Attributes:
        name: Component name, e.g. ``wheel_speed_fraction[1]``.
        feature: The feature it belongs to, e.g. ``wheel_speed_fraction``.
        unit: SI unit of the raw value (``"rad/s"``, ``""`` for dimensionless).
        scale: [unit] The raw value is divided by this before it reaches the policy.
    """

    name: str
    feature: str
    unit: str
    scale: float = Field(gt=0)


class ObservationSpec(Frozen):
    """The ordered, named observation vector the policy consumes."""

    components: tuple[FeatureComponent, ...]

    @model_validator(mode="after")
    def _unique(self) -> ObservationSpec:
        names = [c.name for c in self.components]
        dupes = sorted({n for n in names if names.count(n) > 1})
        if dupes:
            raise ValueError(f"observation components named twice: {dupes}")
        return self

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.components)

    @property
    def size(self) -> int:
        return len(self.components)

    def index(self, name: str) -> int:
        """Position of a named component (raises KeyError with the known names)."""
        try:
            return self.names.index(name)
        except ValueError as exc:
            raise KeyError(f"no observation component {name!r}; known: {list(self.names)}") from exc

    def feature_slice(self, feature: str) -> slice:
        """Positions of every component of one feature, as a slice."""
        idx = [i for i, c in enumerate(self.components) if c.feature == feature]
        if not idx:
            raise KeyError(f"no observation feature {feature!r}")
        return slice(idx[0], idx[-1] + 1)


class ActionSpecItem(Frozen):
    """One macro action as the policy, the operator and the runtime see it.

    Attributes:
        name: Action name (``"charge"``).
        kind: Flight-software behaviour (``drift``, ``charge``, ``desaturate``, ``payload``).
        description: One line for operators.
        instructions: Operator instructions this action expands to (pseudocode lines).
        authority: ``recommend`` (a human approves) or ``autonomous``.
    """

    name: str
    kind: str
    description: str
    instructions: tuple[str, ...]
    authority: Authority = "recommend"


class ActionSpec(Frozen):
    """The ordered macro actions: the policy's Discrete action ``i`` is ``actions[i]``."""

    actions: tuple[ActionSpecItem, ...]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(a.name for a in self.actions)

    def index(self, name: str) -> int:
        try:
            return self.names.index(name)
        except ValueError as exc:
            raise KeyError(f"no action {name!r}; known: {list(self.names)}") from exc
