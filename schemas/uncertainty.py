"""The ``uncertainty:`` section: what a team does not know exactly, as distributions.

Each entry is sampled afresh for every copy of the twin at every reset (training and validation
episodes alike) from that copy's random generator, so a seeded episode draws the same spacecraft
every time (:mod:`twin.uncertainty`). An empty section (the default) draws nothing and leaves
every engine as it is.

A distribution is written ``{normal: {mean: M, std: S}}`` or ``{uniform: {low: L, high: H}}``, in
the entry's dimension (a bare number for a scale, ``"0.005 A*m^2"`` for a dipole). A scale
multiplies the mission file's declared value. Sensor errors are keyed by telemetry column and act
on that column's value before the translator, as a real sensor's would; a fault stops one wheel
or one rod at a sampled time.
"""

from __future__ import annotations

import functools
from typing import Any, ClassVar

import numpy as np
from pydantic import Field, model_serializer, model_validator
from pydantic_core import PydanticCustomError

from schemas.errors import UnitError
from schemas.quantity import DIMENSIONS, Q, parse_difference, parse_quantity
from schemas.specs import Frozen


class Distribution(Frozen):
    """One distribution of an SI value: exactly one of ``normal`` or ``uniform``.

    Attributes:
        normal: ``(mean, std)`` [SI] of a normal distribution.
        uniform: ``(low, high)`` [SI] of a uniform distribution.
    """

    dimension: ClassVar[str] = "dimensionless"
    normal: tuple[float, float] | None = None
    uniform: tuple[float, float] | None = None

    @model_validator(mode="before")
    @classmethod
    def _parse(cls, data: Any) -> Any:
        dim = DIMENSIONS[cls.dimension]
        example = "0.5" if cls.dimension == "dimensionless" else f'"{dim.example}"'
        shape = (f"expected {{normal: {{mean: {example}, std: ...}}}} or "
                 f"{{uniform: {{low: {example}, high: ...}}}}")
        if not isinstance(data, dict) or len(data) != 1 or next(iter(data)) not in ("normal", "uniform"):
            raise PydanticCustomError("distribution", f"{shape}, got {data!r}")
        kind, params = next(iter(data.items()))
        if isinstance(params, tuple | list) and len(params) == 2:  # already parsed (SI)
            return {kind: tuple(float(x) for x in params)}
        keys = ("mean", "std") if kind == "normal" else ("low", "high")
        if not isinstance(params, dict) or set(params) != set(keys):
            raise PydanticCustomError(
                "distribution", f"{kind}: expected the keys {keys[0]} and {keys[1]}, got {params!r}")
        try:
            first = parse_quantity(params[keys[0]], cls.dimension)
            # a spread is a difference (an affine unit's offset does not apply to it)
            second = (parse_difference(params[keys[1]], cls.dimension) if kind == "normal"
                      else parse_quantity(params[keys[1]], cls.dimension))
        except UnitError as exc:
            raise PydanticCustomError("distribution", f"{kind}: {exc}") from exc
        if kind == "normal" and second < 0:
            raise PydanticCustomError("distribution", f"normal: std must be >= 0, got {params['std']!r}")
        if kind == "uniform" and second < first:
            raise PydanticCustomError(
                "distribution", f"uniform: expected low <= high, got {params['low']!r} > {params['high']!r}")
        return {kind: (first, second)}

    @model_serializer
    def _dump(self) -> dict[str, list[float]]:
        # ``{normal: [mean, std]}`` in SI: reads back through the validator unchanged
        kind = "normal" if self.normal is not None else "uniform"
        return {kind: list(getattr(self, kind))}

    def sample(self, rng: np.random.Generator, size: int | tuple[int, ...] = ()) -> np.ndarray:
        """[SI] Draws of shape ``size`` from ``rng``."""
        if self.normal is not None:
            return rng.normal(self.normal[0], self.normal[1], size)
        assert self.uniform is not None  # the validator guarantees one of the two
        return rng.uniform(self.uniform[0], self.uniform[1], size)

    @property
    def mean(self) -> float:
        """[SI] The distribution's mean."""
        if self.normal is not None:
            return self.normal[0]
        assert self.uniform is not None
        return 0.5 * (self.uniform[0] + self.uniform[1])

    def describe(self, unit: str = "") -> str:
        """``normal(mean 1, std 0.03)`` in SI, for ``pipeline check``."""
        u = f" {unit}" if unit else ""
        if self.normal is not None:
            return f"normal(mean {self.normal[0]:.6g}{u}, std {self.normal[1]:.6g}{u})"
        assert self.uniform is not None
        return f"uniform({self.uniform[0]:.6g}{u} .. {self.uniform[1]:.6g}{u})"


@functools.cache
def distribution_of(dimension: str) -> type[Distribution]:
    """The :class:`Distribution` subclass whose values are quantities of ``dimension``."""
    if dimension == "dimensionless":
        return Scale
    return type(f"Distribution_{dimension}", (Distribution,), {"dimension": dimension})


class Scale(Distribution):
    """A dimensionless distribution: a factor on a declared value (``mean: 1.0`` is nominal)."""


class DipoleDistribution(Distribution):
    """[A*m**2] A distribution of a dipole component."""

    dimension: ClassVar[str] = "dipole"


class RateDistribution(Distribution):
    """[1/s] A distribution of a rate (``"3 %/year"``)."""

    dimension: ClassVar[str] = "rate"


class SensorError(Frozen):
    """Errors of one telemetry column, in that column's dimension (checked against the column).

    Attributes:
        noise: Standard deviation of white Gaussian noise added to every reading, as written
            (``"0.01 V"``); the SI value is resolved against the column by
            :func:`sensor_errors`.
        bias: A constant offset drawn once per episode, as written
            (``{normal: {mean: "0 V", std: "0.02 V"}}``).
    """

    noise: str | float | None = None
    bias: dict[str, Any] | None = None

    @model_validator(mode="after")
    def _something(self) -> SensorError:
        if self.noise is None and self.bias is None:
            raise ValueError("give noise, bias or both")
        return self


class _Timed(Frozen):
    """When a fault happens: with ``probability`` per episode, at ``at`` or uniformly within
    ``[0, within]`` of the episode."""

    probability: float = Field(default=1.0, ge=0, le=1)
    within: Q("time", positive=True) | None = None  # type: ignore[valid-type]
    at: Q("time") | None = None  # type: ignore[valid-type]

    @model_validator(mode="after")
    def _when(self) -> _Timed:
        if (self.within is None) == (self.at is None):
            raise ValueError('give exactly one of within ("10 day") or at ("2 h")')
        if self.at is not None and self.at < 0:
            raise ValueError(f"at must be >= 0 s, got {self.at} s")
        return self


class WheelStop(_Timed):
    """A reaction wheel that seizes: from the fault on its speed is held at zero (its momentum
    passes to the body, as a seized bearing's would) and it takes no torque.

    Attributes:
        probability: Chance that the fault happens in an episode, 0-1.
        within: [s] The fault time is uniform in ``[0, within]`` of the episode.
        at: [s] A fixed fault time instead of ``within``.
        wheel: The wheel that fails (default: one of them, uniformly).
    """

    wheel: str | None = None


class RodFail(_Timed):
    """A magnetorquer rod that fails open: from the fault on it produces no dipole.

    Attributes:
        probability: Chance that the fault happens in an episode, 0-1.
        within: [s] The fault time is uniform in ``[0, within]`` of the episode.
        at: [s] A fixed fault time instead of ``within``.
        rod: The rod that fails (default: one of them, uniformly).
    """

    rod: str | None = None


class Faults(Frozen):
    """Actuator faults, each at most once per episode."""

    wheel_stops: WheelStop | None = None
    rod_fails: RodFail | None = None


class UncertaintyConfig(Frozen):
    """The parameters a team does not know exactly (all optional; empty = none).

    Attributes:
        panel_efficiency: Scale on each panel's declared efficiency, drawn per panel.
        panel_degradation: [1/s] Loss rate of panel output: the gain is ``1 - rate * t`` at
            episode time ``t`` (held over each decision interval).
        battery_capacity: Scale on the battery's capacity (fade).
        battery_resistance: Scale on the battery's internal resistance.
        inertia: Scale on the mass's second moment along each body axis (``integral(x^2 dm)``),
            drawn per axis; the moments follow (``J_x = S_y + S_z``), so they always form a
            physical inertia tensor.
        residual_dipole: [A*m**2] Added to the declared residual dipole, drawn per axis.
        disturbance_torque: Scale on the constant disturbance torque.
        sensors: Telemetry column -> its noise and bias.
        faults: A wheel that stops, a rod that fails.
    """

    panel_efficiency: Scale | None = None
    panel_degradation: RateDistribution | None = None
    battery_capacity: Scale | None = None
    battery_resistance: Scale | None = None
    inertia: Scale | None = None
    residual_dipole: DipoleDistribution | None = None
    disturbance_torque: Scale | None = None
    sensors: dict[str, SensorError] = {}
    faults: Faults = Faults()

    @property
    def empty(self) -> bool:
        """True when nothing is uncertain (the twin draws nothing)."""
        return self == UncertaintyConfig()

    @property
    def physics_empty(self) -> bool:
        """True when no engine parameter is uncertain (sensor errors aside)."""
        return self.model_copy(update={"sensors": {}}) == UncertaintyConfig()

    @model_serializer(mode="wrap")
    def _compact(self, handler: Any) -> Any:
        # unset entries are left out, so a section's dump shows only what a team wrote
        data = handler(self)
        if isinstance(data, dict):
            if isinstance(data.get("faults"), dict):
                data["faults"] = {k: v for k, v in data["faults"].items() if v is not None}
            data = {k: v for k, v in data.items() if v not in (None, {})}
        return data


def nominal(mission: Any) -> Any:
    """A :class:`~schemas.mission.MissionConfig` with its ``uncertainty:`` section emptied
    (the declared spacecraft). Typed ``Any``: this module is the leaf ``schemas.mission``
    imports."""
    if mission.uncertainty.empty:
        return mission
    return mission.model_copy(update={"uncertainty": UncertaintyConfig()})


def uncertainty_problems(mission: Any):
    """``(path, message)`` for each entry that does not fit the mission: an unknown column, a
    noise in the wrong dimension, a fault naming a wheel or rod the spacecraft lacks."""
    u = mission.uncertainty
    columns = mission.telemetry.columns
    for name, err in u.sensors.items():
        where = f"uncertainty.sensors.{name}"
        if name not in columns:
            import difflib

            close = difflib.get_close_matches(name, list(columns), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            yield where, f"no telemetry column {name!r}{hint}"
            continue
        try:
            _resolve(err, _column_dimension(mission, name))
        except (UnitError, ValueError) as exc:
            yield where, str(exc)
    wheels = [w.name for w in mission.reaction_wheels]
    stop = u.faults.wheel_stops
    if stop is not None and stop.wheel is not None and stop.wheel not in wheels:
        yield "uncertainty.faults.wheel_stops.wheel", f"no wheel {stop.wheel!r}; have {wheels}"
    rods = [m.name for m in mission.magnetorquers]
    fail = u.faults.rod_fails
    if fail is not None and not rods:
        yield "uncertainty.faults.rod_fails", "the spacecraft has no magnetorquers"
    elif fail is not None and fail.rod is not None and fail.rod not in rods:
        yield "uncertainty.faults.rod_fails.rod", f"no rod {fail.rod!r}; have {rods}"


def _column_dimension(mission: Any, column: str) -> str:
    """The dimension a column's values measure (its declared ``quantity``); ValueError for a
    column that carries a state, a flag or a clock."""
    col = mission.telemetry.columns[column]
    signal = col.feeds.split("[")[0].strip()
    if signal == "validity" or col.states or col.threshold is not None:
        raise ValueError("the column carries a state or a flag, not a measurement; "
                         "noise and bias apply to measured values")
    if signal in ("eclipse", "battery_current_direction", "gps_week", "time"):
        raise ValueError(f"the column carries {signal!r}, a state or a clock, not a measurement; "
                         "noise and bias apply to measured values")
    return col.quantity


def _resolve(err: SensorError, dimension: str) -> tuple[float, Distribution | None]:
    noise = 0.0 if err.noise is None else parse_difference(err.noise, dimension)
    if noise < 0:
        raise ValueError(f"noise must be >= 0, got {err.noise!r}")
    bias = None
    if err.bias is not None:
        from pydantic import ValidationError

        try:
            bias = distribution_of(dimension).model_validate(err.bias)
        except ValidationError as exc:
            raise ValueError(f"bias: {exc.errors()[0]['msg']}") from exc
    return noise, bias


def sensor_errors(mission: Any) -> dict[str, tuple[float, Distribution | None]]:
    """Column -> ``(noise std [SI], bias distribution [SI] or None)``, checked against the
    columns (the mission validator has already refused what does not fit)."""
    return {name: _resolve(err, _column_dimension(mission, name))
            for name, err in mission.uncertainty.sensors.items()}
