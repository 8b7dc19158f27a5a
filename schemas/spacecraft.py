"""The spacecraft's hardware as a mission file describes it: bus, panels, wheels, rods, battery.

Every dimensioned field is parsed from a string with its unit and held in SI; the field
docstrings give that SI unit in brackets.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from pydantic import Field, ValidationInfo, field_validator, model_validator

from schemas.quantity import Q
from schemas.specs import Frozen

UNIT_VECTOR_TOLERANCE = 1e-3


def unit_vector(value: tuple[float, ...] | list[float], what: str) -> tuple[float, float, float]:
    """Check a body-frame direction and return it normalised.

    Vectors within 1e-3 of unit length are normalised silently (so ``0.577`` is fine);
    anything else is an error that suggests the normalised vector.
    """
    v = np.asarray(value, dtype=float)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"expected 3 finite numbers like [0, 0, 1], got {list(value)}")
    norm = float(np.linalg.norm(v))
    if norm == 0.0:
        raise ValueError(f"expected a unit vector for {what}, got the zero vector")
    if abs(norm - 1.0) > UNIT_VECTOR_TOLERANCE:
        hint = ", ".join(f"{x:.4f}" for x in v / norm)
        raise ValueError(
            f"expected a unit vector, got {list(value)} with length {norm:.4g} "
            f"(did you mean [{hint}]?)"
        )
    return tuple(float(x) for x in v / norm)  # type: ignore[return-value]


class Bus(Frozen):
    """The spacecraft body.

    Attributes:
        mass: [kg] Total mass.
        dimensions: [m] Box edge lengths along body x, y, z.
        inertia: [kg*m**2] Principal moments about body x, y, z; derived from a uniform box
            of ``mass`` and ``dimensions`` when omitted.
        residual_dipole_B: [A*m**2] Residual magnetic dipole in the body frame.
        drag_area: [m**2] Cross-section for drag (unused by the default twin).
    """

    mass: Q("mass", positive=True)  # type: ignore[valid-type]
    dimensions: Q("length", vector=3)  # type: ignore[valid-type]
    inertia: Q("inertia", vector=3) | None = None  # type: ignore[valid-type]
    residual_dipole_B: Q("dipole", vector=3) = (0.0, 0.0, 0.0)  # type: ignore[valid-type]

    @field_validator("dimensions")
    @classmethod
    def _positive_dimensions(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        if any(x <= 0 for x in v):
            raise ValueError(f"expected three positive lengths like \"[0.1, 0.1, 0.34] m\", got {v}")
        return v

    @field_validator("inertia")
    @classmethod
    def _positive_inertia(cls, v: tuple[float, ...] | None) -> tuple[float, ...] | None:
        if v is not None and any(x <= 0 for x in v):
            raise ValueError(f"expected three positive principal moments, got {v}")
        return v

    @property
    def inertia_B(self) -> np.ndarray:
        """[kg*m**2] The 3x3 inertia matrix (diagonal, principal axes = body axes)."""
        if self.inertia is not None:
            return np.diag(self.inertia)
        a, b, c = self.dimensions
        m = self.mass
        return np.diag([m * (b * b + c * c) / 12, m * (a * a + c * c) / 12, m * (a * a + b * b) / 12])

    @property
    def volume_m3(self) -> float:
        """[m**3] Box volume."""
        return math.prod(self.dimensions)


class SolarPanel(Frozen):
    """A solar panel (body-mounted or deployed at a fixed angle).

    Attributes:
        name: Panel name, used in telemetry and messages.
        area: [m**2] Active cell area.
        efficiency: Cell efficiency, 0-1.
        normal_B: Outward normal in the body frame (unit vector).
    """

    name: str
    area: Q("area", positive=True)  # type: ignore[valid-type]
    efficiency: float = Field(gt=0, le=1)
    normal_B: tuple[float, float, float]

    @field_validator("normal_B")
    @classmethod
    def _unit(cls, v: tuple[float, ...]) -> tuple[float, float, float]:
        return unit_vector(v, "normal_B")


class ReactionWheel(Frozen):
    """A reaction wheel.

    Attributes:
        name: Wheel name.
        axis_B: Spin axis in the body frame (unit vector).
        inertia: [kg*m**2] Rotor inertia about the spin axis.
        max_speed: [rad/s] Speed limit; reaching it is a failure.
        max_torque: [N*m] Motor torque limit.
        base_power: [W] Electrical power drawn while the wheel is powered.
        efficiency: Electrical-to-mechanical efficiency for the mechanical-power term, 0-1.
    """

    name: str
    axis_B: tuple[float, float, float]
    inertia: Q("inertia", positive=True)  # type: ignore[valid-type]
    max_speed: Q("angular_velocity", positive=True)  # type: ignore[valid-type]
    max_torque: Q("torque", positive=True)  # type: ignore[valid-type]
    base_power: Q("power") = 0.0  # type: ignore[valid-type]
    efficiency: float = Field(default=0.5, gt=0, le=1)

    @field_validator("axis_B")
    @classmethod
    def _unit(cls, v: tuple[float, ...]) -> tuple[float, float, float]:
        return unit_vector(v, "axis_B")

    @property
    def max_momentum_Nms(self) -> float:
        """[N*m*s] Momentum at the speed limit."""
        return self.inertia * self.max_speed


class Magnetorquer(Frozen):
    """A magnetic torque rod.

    Attributes:
        name: Rod name.
        axis_B: Dipole axis in the body frame (unit vector).
        max_dipole: [A*m**2] Largest dipole the rod can produce.
        power: [W] Electrical power at full dipole (scales linearly with |dipole|).
    """

    name: str
    axis_B: tuple[float, float, float]
    max_dipole: Q("dipole", positive=True)  # type: ignore[valid-type]
    power: Q("power") = 0.0  # type: ignore[valid-type]

    @field_validator("axis_B")
    @classmethod
    def _unit(cls, v: tuple[float, ...]) -> tuple[float, float, float]:
        return unit_vector(v, "axis_B")


class Thruster(Frozen):
    """A cold-gas or electric thruster usable for momentum dumping.

    Attributes:
        name: Thruster name.
        position_B: [m] Location in the body frame.
        direction_B: Thrust direction in the body frame (unit vector).
        max_thrust: [N] Thrust when firing.
        power: [W] Electrical power while firing.
    """

    name: str
    position_B: Q("length", vector=3)  # type: ignore[valid-type]
    direction_B: tuple[float, float, float]
    max_thrust: Q("force", positive=True)  # type: ignore[valid-type]
    power: Q("power") = 0.0  # type: ignore[valid-type]

    @field_validator("direction_B")
    @classmethod
    def _unit(cls, v: tuple[float, ...]) -> tuple[float, float, float]:
        return unit_vector(v, "direction_B")


class Range(Frozen):
    """A uniform range ``[low, high]`` of a dimensionless value (fractions, signs)."""

    low: float
    high: float

    @model_validator(mode="after")
    def _ordered(self) -> Range:
        if self.high < self.low:
            raise ValueError(f"expected low <= high, got low={self.low}, high={self.high}")
        return self


def charge_range(v: Range | None) -> Range | None:
    """A range of charge fractions: within [0, 1]."""
    if v is not None and (v.low < 0 or v.high > 1):
        raise ValueError(f"expected fractions within [0, 1], got [{v.low}, {v.high}]")
    return v


def wheel_fraction_range(v: Range | None) -> Range | None:
    """A range of signed wheel speed fractions: strictly within (-1, 1) (1 is the limit)."""
    if v is not None and (v.low <= -1 or v.high >= 1):
        raise ValueError(f"expected fractions strictly within (-1, 1), got [{v.low}, {v.high}]")
    return v


def wheel_saturation_range(v: Range | None) -> Range | None:
    """A range of wheel saturations (``|speed| / limit``): within [0, 1) (1 is the limit)."""
    if v is not None and (v.low < 0 or v.high >= 1):
        raise ValueError(f"expected saturations within [0, 1), got [{v.low}, {v.high}]")
    return v


class Battery(Frozen):
    """The battery.

    Attributes:
        capacity: [J] Usable stored energy when full; a capacity in ``A*h`` (as cell datasheets
            give it) is turned into energy with ``nominal_voltage``.
        initial_charge: Charge fraction at reset, drawn uniformly from this range.
        charge_efficiency: Fraction of input power stored, 0-1.
        discharge_efficiency: Fraction of drawn energy delivered to loads, 0-1.
        soc_curve: State-of-charge points of the open-circuit voltage curve (ascending, 0-1).
        ocv_curve: [V] Open-circuit voltage at each ``soc_curve`` point (ascending).
        internal_resistance: [ohm] Series resistance (terminal voltage = OCV + I R).
        nominal_voltage: [V] Voltage that turns charge (``A*h``) into energy: a capacity, a
            remaining-capacity telemetry column.
        charge_voltage: [V] The charger's constant-voltage limit: the terminal voltage the
            charge current tapers to hold (CC-CV). Default: the top of ``ocv_curve``, the
            cell's full-charge open-circuit voltage.
        charge_current: [A] The charger's constant-current limit; default none (the panels'
            power limits the current).
    """

    capacity: Q("energy", positive=True)  # type: ignore[valid-type]
    initial_charge: Range = Range(low=0.5, high=0.5)
    charge_efficiency: float = Field(default=1.0, gt=0, le=1)
    discharge_efficiency: float = Field(default=1.0, gt=0, le=1)
    soc_curve: tuple[float, ...] = (0.0, 0.1, 0.5, 0.9, 1.0)
    ocv_curve: tuple[Q("voltage", positive=True), ...] = (6.0, 6.8, 7.4, 8.0, 8.4)  # type: ignore
    internal_resistance: Q("resistance") = 0.1  # type: ignore[valid-type]
    nominal_voltage: Q("voltage", positive=True) = 7.4  # type: ignore[valid-type]
    charge_voltage: Q("voltage", positive=True) | None = None  # type: ignore[valid-type]
    charge_current: Q("current", positive=True) | None = None  # type: ignore[valid-type]

    _fraction = field_validator("initial_charge")(charge_range)

    @field_validator("charge_voltage")
    @classmethod
    def _charge_voltage(cls, value: float | None, info: ValidationInfo) -> float | None:
        # the battery starts at up to initial_charge.high: the charger's limit must be above it
        d = info.data
        if value is None or not {"initial_charge", "soc_curve", "ocv_curve"} <= d.keys():
            return value
        soc, ocv = d["soc_curve"], d["ocv_curve"]
        if len(soc) != len(ocv) or len(soc) < 2:
            return value  # the curve's own error says it
        start = float(np.interp(d["initial_charge"].high, soc, ocv))
        if value < start:
            raise ValueError(
                f"{value:g} V is below the open-circuit voltage {start:.4g} V at "
                f"initial_charge.high ({d['initial_charge'].high:g}): the battery would start "
                "above the charger's limit; hint: give the cell's charge voltage (the top of "
                "ocv_curve when omitted) or lower initial_charge.high"
            )
        return value

    @model_validator(mode="before")
    @classmethod
    def _charge_capacity(cls, data: Any) -> Any:
        # "2.6 A*h" -> the energy it holds at the nominal voltage
        if isinstance(data, dict) and isinstance(data.get("capacity"), str):
            from schemas.errors import UnitError
            from schemas.quantity import parse_quantity

            try:
                charge = parse_quantity(data["capacity"], "charge")
            except UnitError:
                return data  # an energy (or an error the field reports)
            volts = parse_quantity(data.get("nominal_voltage", "7.4 V"), "voltage")
            return {**data, "capacity": f"{charge * volts!r} J"}
        return data

    @model_validator(mode="after")
    def _curve(self) -> Battery:
        soc, ocv = np.asarray(self.soc_curve), np.asarray(self.ocv_curve)
        if len(soc) != len(ocv) or len(soc) < 2:
            raise ValueError(
                f"soc_curve and ocv_curve need the same length (>= 2), got {len(soc)} and {len(ocv)}"
            )
        if np.any(np.diff(soc) <= 0) or np.any(np.diff(ocv) <= 0):
            raise ValueError("soc_curve and ocv_curve must both strictly increase")
        if soc[0] > 0 or soc[-1] < 1:
            raise ValueError(f"soc_curve must span 0 to 1, got {soc[0]} to {soc[-1]}")
        return self

    @property
    def charge_voltage_V(self) -> float:
        """[V] The constant-voltage limit, ``charge_voltage`` or the top of ``ocv_curve``."""
        return float(self.ocv_curve[-1] if self.charge_voltage is None else self.charge_voltage)

    @property
    def charge_current_A(self) -> float:
        """[A] The constant-current limit, ``inf`` when none is declared."""
        return math.inf if self.charge_current is None else float(self.charge_current)

    @property
    def full_charge_fraction(self) -> float:
        """The state of charge where the open-circuit voltage reaches the charge voltage: the
        most the charger fills (1 unless ``charge_voltage`` is below the curve's top)."""
        return float(np.interp(self.charge_voltage_V, self.ocv_curve, self.soc_curve))


class Loads(Frozen):
    """Electrical loads per mode.

    Attributes:
        base: [W] Always on (computer, radio, heaters).
        adcs: [W] Added while the attitude controller runs (any action but drift).
        payload: [W] Added while a payload action runs.
        desaturation: [W] Added while momentum is being dumped (besides the rods' own power).
    """

    base: Q("power") = 0.0  # type: ignore[valid-type]
    adcs: Q("power") = 0.0  # type: ignore[valid-type]
    payload: Q("power") = 0.0  # type: ignore[valid-type]
    desaturation: Q("power") = 0.0  # type: ignore[valid-type]


class Disturbances(Frozen):
    """Disturbance torques.

    Attributes:
        constant_torque_B: [N*m] Constant body-frame torque.
        gravity_gradient: Model the gravity-gradient torque.
        residual_dipole: Model the torque of ``spacecraft.residual_dipole_B`` in Earth's field.
    """

    constant_torque_B: Q("torque", vector=3) = (0.0, 0.0, 0.0)  # type: ignore[valid-type]
    gravity_gradient: bool = True
    residual_dipole: bool = True


class Control(Frozen):
    """Attitude control (MRP feedback) and momentum-dumping gains.

    Attributes:
        K: [N*m] Proportional gain on the MRP error.
        P: [N*m*s] Derivative gain on the rate error.
        max_slew_rate: [rad/s] Reference rate limit for slews.
        desat_gain: [1/s] Momentum-dumping gain k in m = k (h x B) / |B|^2.
    """

    K: Q("torque", positive=True) = 1e-4  # type: ignore[valid-type]
    P: Q("angular_momentum", positive=True) = 2e-3  # type: ignore[valid-type]
    max_slew_rate: Q("angular_velocity", positive=True) = 0.0174533  # type: ignore[valid-type]
    desat_gain: Q("rate", positive=True) = 0.003  # type: ignore[valid-type]
