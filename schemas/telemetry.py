"""Telemetry signals and the onboard translator config.

A mission's telemetry map names, for each telemetry column, the signal it carries. Signals are
the translator's inputs (raw measurements the bus computer reports); observation features are
derived from them as onboard software would. This module is unit-free: by the time a bundle is
built every column's unit has been checked with unyt and resolved into an SI factor.
"""

from __future__ import annotations

import re

from pydantic import Field, SerializationInfo, SerializerFunctionWrapHandler, model_serializer

from schemas.specs import Frozen

#: Signal name (without index) -> (dimension, number of components or 0 for "one per wheel").
SIGNALS: dict[str, tuple[str, int]] = {
    "time": ("time", 1),
    "attitude_rpy": ("angle", 3),
    "sigma_BN": ("dimensionless", 3),
    "omega_BN_B": ("angular_velocity", 3),
    "r_BN_N": ("length", 3),
    "v_BN_N": ("velocity", 3),
    "wheel_speed": ("angular_velocity", 0),
    "battery_voltage": ("voltage", 1),
    "battery_current": ("current", 1),
    "battery_current_direction": ("dimensionless", 1),
    "battery_charge": ("energy", 1),
    "sun_B": ("dimensionless", 3),
    "eclipse": ("dimensionless", 1),
    # a quaternion's components in the order the ADCS reports them (vector_only: [0..2])
    "quaternion": ("dimensionless", 4),
    "battery_soc": ("dimensionless", 1),
    "battery_charge_remaining": ("charge", 1),
    "B_B": ("magnetic_field", 3),
    "gps_week": ("dimensionless", 1),
}
#: What a column may feed besides a signal: carried to the decision record and the downlink,
#: never to the policy (``housekeeping``), or a flag that voids named signals (``validity``).
CARRIED = ("housekeeping", "validity")
#: Names of the states a mapped column's raw values stand for, and the value each is onboard.
#: ``unknown`` voids the signal for that record (a three-state eclipse flag's ``-1``).
STATE_VALUES: dict[str, dict[str, float | None]] = {
    "battery_current_direction": {"charging": 1.0, "discharging": -1.0},
    "eclipse": {"sunlit": 0.0, "eclipse": 1.0, "unknown": None},
    "validity": {"valid": 1.0, "invalid": 0.0},
}
#: Sensor groups a mounting rotation (sensor frame -> body frame) applies to, by signal.
MOUNTED = {"gyro": "omega_BN_B", "sun_sensor": "sun_B", "magnetometer": "B_B", "wheels": "wheel_speed"}

_SIGNAL = re.compile(r"^([A-Za-z_]+)(?:\[(\d+)\])?$")


def parse_signal(text: str, n_wheels: int) -> tuple[str, int | None]:
    """Split ``"wheel_speed[2]"`` into ``("wheel_speed", 2)`` and check it exists
    (``housekeeping`` and ``validity`` come back as they are, without an index).

    Raises:
        ValueError: unknown signal, missing or out-of-range index.
    """
    if text.strip() in CARRIED:
        return text.strip(), None
    match = _SIGNAL.match(text.strip())
    if match is None or match.group(1) not in SIGNALS:
        import difflib

        base = match.group(1) if match else text
        close = difflib.get_close_matches(base, [*SIGNALS, *CARRIED], n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ValueError(
            f"unknown telemetry signal {text!r}{hint}; known: {sorted(SIGNALS)}, or "
            "housekeeping (carried to the downlink, never to the policy) or validity (a flag)"
        )
    name, index = match.group(1), match.group(2)
    count = SIGNALS[name][1] or n_wheels
    if count == 1:
        if index is not None:
            raise ValueError(f"signal {name!r} is a scalar; write it without an index")
        return name, None
    if index is None:
        raise ValueError(f"signal {name!r} has {count} components; write e.g. {name}[0]")
    if int(index) >= count:
        raise ValueError(f"signal {text!r}: index out of range, {name} has {count} components")
    return name, int(index)


def signal_dimension(name: str) -> str:
    return SIGNALS[name][0]


def _drop_defaults(model: Frozen, data: dict, names: tuple[str, ...]) -> dict:
    """``data`` without the fields of ``names`` that hold their default: a config that uses no
    conversion serialises as before conversions existed (bundle hashes, packet layout ids)."""
    fields = type(model).model_fields
    for name in names:
        if name in data and getattr(model, name) == fields[name].get_default(call_default_factory=True):
            data.pop(name)
    return data


class TranslatorColumn(Frozen):
    """One telemetry column as the onboard translator reads it.

    Attributes:
        column: The column name in the telemetry record.
        signal: The signal it carries, e.g. ``wheel_speed[1]``.
        unit: The unit the column is written in (for messages).
        si_factor: Multiply the column's value by this to get SI.
        valid_min: [SI] Lowest plausible value; below it the record is refused.
        valid_max: [SI] Highest plausible value; above it the record is refused.
        unit_spellings: Other spellings of units a record may give for this column, each
            with the factor that converts a value in it to ``unit`` (resolved with unyt when
            the bundle is built; onboard they are looked up, never parsed).
        quantity: The column's dimension when it feeds no signal (``housekeeping``,
            ``validity``); empty for a signal (its dimension is the signal's).
        si_offset: [SI] Added after ``si_factor``: an affine unit (``degC`` -> K: 273.15).
        decode: Integer decoding of the raw value before scaling: ``int16``, ``uint8``,
            ``int12`` (sign extension of a 12-bit field)...; empty: the value is a number.
        scale: Value in ``unit`` = ``scale * raw + offset`` (after decoding).
        offset: [unit] See ``scale``.
        states: Raw value (as text, e.g. ``"1"``) -> state name (``charging``, ``eclipse``,
            ``unknown``, ``invalid``...; :data:`STATE_VALUES`); a value not listed is refused.
        threshold: Raw value at which ``above`` starts (``threshold <= raw``); below it,
            ``below`` (state names, as ``states``).
        above: See ``threshold``.
        below: See ``threshold``.
        sign: A signed battery current: +1 when a positive value charges, -1 when it
            discharges; 0 for a magnitude (its direction in another column).
        voids: For a validity flag: the signals (``sun_B``, ``quaternion``) or signal
            components void while the flag reads ``invalid``.
        max_age_s: [s] How old the latest value may be when a record lacks the column (a
            partial record, another beacon type); None: every record must carry it.
    """

    column: str
    signal: str
    unit: str
    si_factor: float
    valid_min: float | None = None
    valid_max: float | None = None
    unit_spellings: dict[str, float] = {}
    quantity: str = ""
    si_offset: float = 0.0
    decode: str = ""
    scale: float = 1.0
    offset: float = 0.0
    states: dict[str, str] = {}
    threshold: float | None = None
    above: str = ""
    below: str = ""
    sign: float = 0.0
    voids: tuple[str, ...] = ()
    max_age_s: float | None = None

    @model_serializer(mode="wrap")
    def _omit_defaults(
        self, handler: SerializerFunctionWrapHandler, info: SerializationInfo
    ) -> dict:
        # a column without spellings or conversions serialises as before they existed
        return _drop_defaults(self, handler(self), _COLUMN_OPTIONAL)

    @property
    def raw(self) -> bool:
        """True for a column of raw counts or codes (decoded, scaled or state-mapped): its
        value has no unit of its own, and a record's units header names none for it."""
        return bool(self.decode or self.states) or self.scale != 1.0 or self.offset != 0.0 or (
            self.threshold is not None)

    @property
    def carried(self) -> bool:
        """True for a column that feeds no signal (housekeeping or a validity flag)."""
        return self.signal in CARRIED


_COLUMN_OPTIONAL = (
    "unit_spellings", "quantity", "si_offset", "decode", "scale", "offset", "states",
    "threshold", "above", "below", "sign", "voids", "max_age_s",
)


class QuaternionConfig(Frozen):
    """An ADCS quaternion's convention, resolved on the ground into one linear map.

    Attributes:
        order: ``scalar_first``, ``scalar_last`` or ``vector_only`` (as the mission declares).
        matrix: Row-major 4 x 4 map from the reported components (``quaternion[0..3]``; for
            ``vector_only`` the rebuilt scalar is component 3) to the Euler parameters
            ``(b0, b1, b2, b3)`` of [BN] in the twin's inertial frame: the component order,
            the product convention, the direction and the frame rotation in one.
        norm_tolerance: Largest ``| |q| - 1 |`` accepted; a record beyond it is refused.
    """

    order: str
    matrix: tuple[float, ...] = Field(min_length=16, max_length=16)
    norm_tolerance: float = Field(gt=0, lt=1)


class ClockConfig(Frozen):
    """How the ``time`` column's counter becomes mission time (seconds since the orbit epoch).

    Attributes:
        system: ``utc``, ``tai``, ``gps`` or ``uptime`` (as declared).
        offset_s: [s] Mission time at counter zero, leap seconds resolved on the ground.
        uptime: True for a counter that restarts at a reboot (resets are detected onboard).
        source: ``onboard`` (the bus computer's clock) or ``station`` (a ground station's
            reception time, for beacons).
    """

    system: str
    offset_s: float
    uptime: bool = False
    source: str = "onboard"


class TranslatorConfig(Frozen):
    """Everything the onboard translator needs, resolved on the ground when the bundle is built.

    Attributes:
        columns: One entry per telemetry column, matched by name, never by position.
        n_wheels: Number of reaction wheels.
        wheel_max_speed_rad_s: [rad/s] Per wheel, the speed at which the fraction is 1.
        battery_capacity_J: [J] Battery capacity.
        battery_soc: State-of-charge grid of the open-circuit voltage curve.
        battery_ocv_V: [V] Open-circuit voltage at each state of charge.
        battery_internal_resistance_ohm: [ohm] Series resistance used to correct the voltage.
        battery_nominal_voltage_V: [V] Turns a remaining capacity (A*s) into energy; set only
            when a column feeds ``battery_charge_remaining``.
        quaternion: The attitude quaternion's convention, when columns feed ``quaternion``.
        mounting: Sensor group (:data:`MOUNTED`) -> row-major rotation [B S] from the sensor
            frame to the body frame (3 x 3; ``wheels``: n x n over the wheel channels); a
            group not listed is mounted on the body axes.
        clock: The time column's clock; None: the column is mission time in its unit.
    """

    columns: tuple[TranslatorColumn, ...]
    n_wheels: int = Field(ge=1)
    wheel_max_speed_rad_s: tuple[float, ...]
    battery_capacity_J: float = Field(gt=0)
    battery_soc: tuple[float, ...]
    battery_ocv_V: tuple[float, ...]
    battery_internal_resistance_ohm: float = Field(ge=0)
    battery_nominal_voltage_V: float | None = None
    quaternion: QuaternionConfig | None = None
    mounting: dict[str, tuple[float, ...]] = {}
    clock: ClockConfig | None = None

    @model_serializer(mode="wrap")
    def _omit_defaults(
        self, handler: SerializerFunctionWrapHandler, info: SerializationInfo
    ) -> dict:
        return _drop_defaults(self, handler(self), _CONFIG_OPTIONAL)

    def without_spellings(self) -> TranslatorConfig:
        """The config without unit spellings (what a downlink layout needs of it)."""
        return self.model_copy(update={"columns": tuple(
            c.model_copy(update={"unit_spellings": {}}) for c in self.columns)})


_CONFIG_OPTIONAL = ("battery_nominal_voltage_V", "quaternion", "mounting", "clock")
