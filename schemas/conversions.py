"""The ``telemetry:`` section of the mission file: columns, their conversions, and their
resolution into the onboard translator's plain numbers.

A column names what it carries (``feeds``: a translator signal, ``housekeeping`` or
``validity``), its quantity and unit, and how the bus computer wrote it: an integer decoding
(``int16``, ``uint8``, ``int12`` for the sign extension of a 12-bit field), a ``scale`` and
``offset`` from raw counts to the unit, affine units (``degC``), state mappings (a current
direction, a three-state eclipse flag, a validity flag), a signed current, and how old its
latest value may be (``max_age``) when a record lacks it. The section also declares the
attitude quaternion's convention, the sensor mountings and the spacecraft clock.

:func:`translator_config` resolves all of it on the ground (unyt for units, the leap-second
table, the TEME rotation at the mission epoch) into a unit-free
:class:`~schemas.telemetry.TranslatorConfig`; :func:`telemetry_problems` is the mission-wide
check ``pipeline check`` runs.
"""

from __future__ import annotations

import re
from datetime import UTC, datetime
from typing import Any, Literal

import numpy as np
from pydantic import Field, field_validator, model_validator
from pydantic_core import PydanticCustomError

from schemas.errors import UnitError
from schemas.quantity import DIMENSIONS, Q, parse_quantity, unit_affine, unit_spellings
from schemas.sources import Sources, SourcesField
from schemas.specs import Frozen
from schemas.telemetry import (
    CARRIED,
    MOUNTED,
    SIGNALS,
    STATE_VALUES,
    ClockConfig,
    QuaternionConfig,
    TranslatorColumn,
    TranslatorConfig,
    parse_signal,
    signal_dimension,
)

#: The functions below read a :class:`~schemas.mission.MissionConfig` (typed ``Any``: the
#: mission module imports this one).
MissionConfig = Any

#: ``int16``, ``uint8``, ``int12``: a two's-complement or unsigned field of N bits.
DECODE = re.compile(r"^(u?)int(\d+)$")
QUATERNION_ORDERS = ("scalar_first", "scalar_last", "vector_only")
FRAMES = ("J2000", "GCRF", "TEME")
#: Signals a state mapping or threshold may feed (their raw values are codes, not measurements).
MAPPED = tuple(STATE_VALUES)
#: Clock epochs by system when none is declared (GPS time starts 1980-01-06).
GPS_EPOCH = datetime(1980, 1, 6, tzinfo=UTC)
SCALES = {"s": 1.0, "ms": 1e-3, "us": 1e-6}


class Threshold(Frozen):
    """A state read from a raw value by a threshold: ``above`` from ``at`` up, else ``below``."""

    at: float
    above: str
    below: str


class TelemetryColumn(Frozen):
    """One telemetry column of the bus computer's records.

    Attributes:
        quantity: Dimension of what the column carries (``angular_velocity``, ``temperature``...).
        unit: Unit of the (converted) value (``rpm``, ``mV``, ``degC``...), checked against
            ``quantity``.
        feeds: Translator signal it carries (``wheel_speed[0]``, ``quaternion[2]``), or
            ``housekeeping`` (carried to the decision record and the downlink, never to the
            policy), or ``validity`` (a flag voiding the signals in ``voids``).
        valid_range: Plausible range in ``unit`` (after conversion); outside it the record is
            refused.
        decode: Integer decoding of the raw value before scaling (``int16``, ``uint8``,
            ``int12``...): a raw value that is not an integer is refused.
        scale: ``value [unit] = scale * raw + offset`` (after decoding).
        offset: [unit] See ``scale``.
        sign: For ``battery_current``: the current is signed, and ``charging_positive`` or
            ``discharging_positive`` says which way; without it the column is a magnitude and a
            ``battery_current_direction`` column gives the direction.
        states: Raw value -> state, for ``battery_current_direction`` (``charging``,
            ``discharging``), ``eclipse`` (``sunlit``, ``eclipse``, ``unknown``: the signal is
            void) and ``validity`` (``valid``, ``invalid``).
        threshold: A state from a raw threshold instead of ``states``.
        voids: For ``validity``: signals (``sun_B``) or components (``omega_BN_B[1]``) void
            while the flag reads ``invalid``.
        max_age: How old its latest value may be when a record lacks the column (``"90 s"``);
            without it every record must carry the column.
        simulated: For a housekeeping column the twin does not model: the value ``pipeline
            telemetry`` writes (``"20 degC"``).
    """

    quantity: str
    unit: str = ""
    feeds: str
    valid_range: tuple[float, float] | None = None
    decode: str | None = None
    scale: float | None = None
    offset: float | None = None
    sign: Literal["charging_positive", "discharging_positive"] | None = None
    states: dict[int, str] | None = None
    threshold: Threshold | None = None
    voids: tuple[str, ...] = ()
    max_age: Q("time", positive=True) | None = None  # type: ignore[valid-type]
    simulated: str | None = None

    @field_validator("quantity")
    @classmethod
    def _known(cls, v: str) -> str:
        if v not in DIMENSIONS:
            import difflib

            close = difflib.get_close_matches(v, list(DIMENSIONS), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ValueError(f"unknown quantity {v!r}{hint}; known: {', '.join(DIMENSIONS)}")
        return v

    @field_validator("decode")
    @classmethod
    def _decode(cls, v: str | None) -> str | None:
        if v is None:
            return v
        match = DECODE.match(v.strip())
        if match is None or not 2 <= int(match.group(2)) <= 32:
            raise ValueError(
                f"unknown integer decoding {v!r}; expected int8, int16, int32, uint8, uint16, "
                "uint32, or intN / uintN for an N-bit field (2 <= N <= 32; intN sign-extends)"
            )
        return v.strip()

    @model_validator(mode="after")
    def _consistent(self) -> TelemetryColumn:  # noqa: C901 - one flat list of column checks
        try:
            if not (self.quantity == "time" and not self.unit):  # a clock's counter: its scale
                unit_affine(self.unit, self.quantity)
        except UnitError as exc:
            raise PydanticCustomError(
                "telemetry_unit",
                f"unit {self.unit!r} is incompatible with quantity {self.quantity!r}: {exc}",
            ) from exc
        if self.valid_range is not None and self.valid_range[0] > self.valid_range[1]:
            raise ValueError(f"valid_range low > high: {list(self.valid_range)}")
        base = self.feeds.split("[")[0].strip()
        mapped = self.states is not None or self.threshold is not None
        if mapped and base not in MAPPED:
            raise ValueError(
                f"states or threshold map raw codes to states, for {', '.join(MAPPED)}; "
                f"this column feeds {self.feeds!r}"
            )
        if mapped and (self.scale is not None or self.offset is not None or self.decode is not None):
            raise ValueError(
                "a scale, offset or integer decoding applies to a numeric measurement, but this "
                f"column's raw values are state codes ({self.feeds}); map the codes with states "
                "or threshold only"
            )
        if self.states is not None and self.threshold is not None:
            raise ValueError("give states or threshold, not both")
        names = STATE_VALUES.get(base, {})
        given = list((self.states or {}).values())
        if self.threshold is not None:
            given += [self.threshold.above, self.threshold.below]
        for state in given:
            if state not in names:
                raise ValueError(f"unknown state {state!r} for {base}; expected one of {list(names)}")
        if base == "validity" and not self.voids:
            raise ValueError("a validity flag needs voids: the signals it voids, e.g. [sun_B]")
        if self.voids and base != "validity":
            raise ValueError("voids belongs to a column that feeds validity")
        if self.sign is not None and base != "battery_current":
            raise ValueError(f"sign belongs to a battery_current column, not {self.feeds!r}")
        if self.simulated is not None:
            if base != "housekeeping":
                raise ValueError("simulated is for a housekeeping column the twin does not model")
            try:
                parse_quantity(self.simulated, self.quantity)
            except UnitError as exc:
                raise ValueError(f"simulated: {exc}") from exc
        return self

    @property
    def raw_affine(self) -> tuple[float, float]:
        """``(scale, offset)`` from the (decoded) raw value to ``unit``."""
        return (1.0 if self.scale is None else self.scale, 0.0 if self.offset is None else self.offset)


class QuaternionConvention(Frozen):
    """How the ADCS writes its attitude quaternion: declared, never assumed.

    Attributes:
        order: ``scalar_first`` (w, x, y, z), ``scalar_last`` (x, y, z, w) or ``vector_only``
            (x, y, z; the scalar rebuilt as ``sqrt(1 - |v|^2)``, non-negative).
        product: ``hamilton`` (``i j = k``) or ``jpl`` (``i j = -k``, Shuster's convention).
        direction: ``body_to_reference`` (its rotation takes body-frame components to
            reference-frame components) or ``reference_to_body``.
        frame: The reference frame: ``J2000``, ``GCRF`` or ``TEME`` (rotated to the twin's
            inertial frame at the mission epoch).
        norm_tolerance: Largest ``| |q| - 1 |`` accepted; beyond it (or all zero: the
            estimator is off) the record is refused.
    """

    order: str
    product: Literal["hamilton", "jpl"]
    direction: Literal["body_to_reference", "reference_to_body"]
    frame: Literal["J2000", "GCRF", "TEME"]
    norm_tolerance: float = Field(default=0.05, gt=0, lt=1)


class Attitude(Frozen):
    """The ``telemetry.attitude`` section."""

    quaternion: QuaternionConvention


class Rotation(Frozen):
    """A sensor's mounting: the rotation [B S] from its frame to the body frame.

    Attributes:
        axes: The body axis each sensor axis (x, y, z) points along: ``["+y", "-x", "+z"]``.
        dcm: Or the rows of [B S] (``v_B = [B S] v_S``), orthonormal with determinant +1.
    """

    axes: tuple[str, str, str] | None = None
    dcm: tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]] | None = None

    @model_validator(mode="after")
    def _one(self) -> Rotation:
        if (self.axes is None) == (self.dcm is None):
            raise ValueError('give axes (e.g. ["+y", "-x", "+z"]) or dcm, one of them')
        if self.axes is not None:
            for a in self.axes:
                if re.fullmatch(r"[+-][xyz]", a.strip()) is None:
                    raise ValueError(f"axis {a!r}: expected +x, -x, +y, -y, +z or -z")
        m = self.matrix
        if not np.allclose(m @ m.T, np.eye(3), atol=1e-6) or np.linalg.det(m) < 0:
            raise ValueError("the mounting is not a rotation (orthonormal, determinant +1)")
        return self

    @property
    def matrix(self) -> np.ndarray:
        """[B S]."""
        if self.dcm is not None:
            return np.array(self.dcm, dtype=float)
        m = np.zeros((3, 3))
        for j, a in enumerate(self.axes or ()):
            a = a.strip()
            m["xyz".index(a[1]), j] = 1.0 if a[0] == "+" else -1.0
        return m


class Mounting(Frozen):
    """Sensor mountings, each sensor frame -> body frame (identity when not given).

    Attributes:
        gyro: Rotates ``omega_BN_B``.
        sun_sensor: Rotates ``sun_B``.
        magnetometer: Rotates ``B_B``.
        wheels: n x n matrix from the reported wheel channels to the mission's wheels (a
            permutation with signs, for a wheel whose positive spin is the other way).
    """

    gyro: Rotation | None = None
    sun_sensor: Rotation | None = None
    magnetometer: Rotation | None = None
    wheels: tuple[tuple[float, ...], ...] | None = None


class Clock(Frozen):
    """The spacecraft clock the ``time`` column counts.

    Attributes:
        system: ``utc`` (Unix-like, no leap seconds counted), ``tai``, ``gps`` or ``uptime``
            (seconds since boot, restarting at a reboot).
        epoch: The counter's zero (ISO 8601, in the clock's own time scale); defaults: GPS
            1980-01-06 for ``gps``, the mission epoch (the first boot) for ``uptime``.
        scale: The counter's unit: ``s``, ``ms`` or ``us``.
        source: ``onboard``, or ``station`` when beacons are stamped with the receiving
            ground station's UTC time instead (then ``system`` is ``utc``).
    """

    system: Literal["utc", "tai", "gps", "uptime"]
    epoch: datetime | None = None
    scale: Literal["s", "ms", "us"] = "s"
    source: Literal["onboard", "station"] = "onboard"

    @field_validator("epoch")
    @classmethod
    def _utc(cls, v: datetime | None) -> datetime | None:
        return v if v is None or v.tzinfo is not None else v.replace(tzinfo=UTC)

    @model_validator(mode="after")
    def _needs_epoch(self) -> Clock:
        if self.system in ("utc", "tai") and self.epoch is None:
            raise ValueError(f'a {self.system} clock needs its epoch, e.g. epoch: "2000-01-01T00:00:00Z"')
        if self.source == "station" and self.system != "utc":
            raise ValueError("a station's reception time is UTC: system: utc")
        return self


class Telemetry(Frozen):
    """The telemetry map: column name -> quantity, unit, conversion and the signal it feeds.

    Attributes:
        columns: One entry per column the bus computer reports.
        attitude: The attitude quaternion's convention (needed when columns feed ``quaternion``).
        mounting: Sensor mountings (identity by default).
        clock: The clock of the ``time`` column (None: the column is mission time).
        sources: Other sources of these columns (SatNOGS beacons), :mod:`schemas.sources`.
    """

    columns: dict[str, TelemetryColumn]
    attitude: Attitude | None = None
    mounting: Mounting = Mounting()
    clock: Clock | None = None
    sources: SourcesField = Sources()


# -- the mission-wide check ------------------------------------------------------------------


def _fed_signals(mission: MissionConfig):
    """(problems, {signal text: column}) of the mission's columns."""
    n_wheels = len(mission.reaction_wheels)
    fed: dict[str, str] = {}
    problems = []
    for column, spec in mission.telemetry.columns.items():
        where = f"telemetry.columns.{column}"
        try:
            signal, _ = parse_signal(spec.feeds, n_wheels)
        except ValueError as exc:
            problems.append((f"{where}.feeds", str(exc)))
            continue
        if signal in CARRIED:
            for target in spec.voids:
                try:
                    parse_signal(target, n_wheels) if "[" in target else _whole(target)
                except ValueError as exc:
                    problems.append((f"{where}.voids", str(exc)))
            continue
        want = signal_dimension(signal)
        if want != spec.quantity:
            problems.append((
                f"{where}.quantity",
                f"signal {spec.feeds!r} carries {want}, but the column says {spec.quantity!r}",
            ))
        if signal == "time" and spec.max_age is not None:
            problems.append((f"{where}.max_age", "the time column dates every record: it cannot be stale"))
        key = spec.feeds.replace(" ", "")
        if key in fed:
            problems.append((
                f"{where}.feeds", f"signal {key!r} is fed twice, by columns {fed[key]!r} and {column!r}",
            ))
        fed[key] = column
    return problems, fed


def _whole(name: str) -> None:
    if name not in SIGNALS:
        raise ValueError(f"voids: unknown signal {name!r}; known: {sorted(SIGNALS)}")


def telemetry_problems(mission: MissionConfig):
    """Yield ``(path, message)`` for every telemetry problem of the mission (``pipeline check``)."""
    from schemas.features import FEATURE_SIGNALS

    problems, fed = _fed_signals(mission)
    yield from problems
    n_wheels = len(mission.reaction_wheels)
    tel = mission.telemetry
    have = {k.split("[")[0] for k in fed}
    columns = tel.columns
    current = [c for c, s in columns.items() if s.feeds.strip() == "battery_current"]
    signed = bool(current) and columns[current[0]].sign is not None
    if signed:
        have.add("battery_current_direction")  # the sign carries it
        if "battery_current_direction" in fed:
            yield ("telemetry.columns", "a signed battery_current and a battery_current_direction "
                   "column both give the direction; keep one")
    extra = {"BN": [("quaternion",)], "sigma_BN": [("quaternion",)],
             "battery_charge_fraction": [("battery_soc",), ("battery_charge_remaining",)]}
    for feature in mission.observation.features:
        options = list(FEATURE_SIGNALS[feature.name]) + extra.get(feature.name, [])
        if not any(all(s in have for s in option) for option in options):
            need = " or ".join("+".join(o) for o in options)
            yield "telemetry.columns", f"feature {feature.name!r} needs telemetry for {need}"
            continue
        option = next(o for o in options if all(s in have for s in o))
        for s in option:
            if s == "battery_current_direction" and signed:
                continue
            missing = _missing_components(s, fed, n_wheels, tel)
            if missing:
                yield "telemetry.columns", f"no column feeds {', '.join(missing)}"
    quaternion = [c for c, s in columns.items() if s.feeds.split("[")[0].strip() == "quaternion"]
    if quaternion and tel.attitude is None:
        yield ("telemetry.attitude", f"columns {quaternion} feed a quaternion: declare its convention "
               "(attitude.quaternion: order, product, direction, frame); it is never assumed")
    if tel.attitude is not None:
        order = tel.attitude.quaternion.order
        if order not in QUATERNION_ORDERS:
            yield ("telemetry.attitude.quaternion.order",
                   f"unknown quaternion order {order!r} for columns {quaternion or '(none)'}; "
                   f"expected one of {', '.join(QUATERNION_ORDERS)}")
        elif order == "vector_only" and "quaternion[3]" in fed:
            yield (f"telemetry.columns.{fed['quaternion[3]']}.feeds",
                   "a vector_only quaternion has components quaternion[0..2] (x, y, z) only")
        if not quaternion:
            yield "telemetry.attitude", "an attitude convention is declared, but no column feeds quaternion"
    if "battery_charge_remaining" in have and mission.battery.nominal_voltage <= 0:
        yield "battery.nominal_voltage", "a remaining capacity in A*h needs the nominal voltage"
    wheels = tel.mounting.wheels
    if wheels is not None:
        m = np.array(wheels, dtype=float)
        if m.shape != (n_wheels, n_wheels):
            yield ("telemetry.mounting.wheels",
                   f"expected a {n_wheels} x {n_wheels} matrix (one row per wheel), got {m.shape}")
        elif abs(np.linalg.det(m)) < 1e-9:
            yield "telemetry.mounting.wheels", "the matrix is singular: some wheel is not reported"
    time_cols = [c for c, s in columns.items() if s.feeds.strip() == "time"]
    for c in time_cols:
        if tel.clock is None and not columns[c].unit:
            yield (f"telemetry.columns.{c}.unit",
                   'the time column needs its unit ("s"), or a telemetry.clock that gives its scale')
    if tel.clock is not None:
        if not time_cols:
            yield "telemetry.clock", "a clock is declared, but no column feeds time"
        for c in time_cols:
            unit = columns[c].unit
            if unit and unit != tel.clock.scale:
                yield (f"telemetry.columns.{c}.unit",
                       f"the clock counts in {tel.clock.scale}, the column says {unit!r}; keep one")
        if "gps_week" in fed and tel.clock.system != "gps":
            yield f"telemetry.columns.{fed['gps_week']}.feeds", "gps_week needs a gps clock"


def _missing_components(signal: str, fed: dict[str, str], n_wheels: int, tel: Telemetry) -> list[str]:
    count = SIGNALS[signal][1] or n_wheels
    if signal == "quaternion" and tel.attitude is not None and tel.attitude.quaternion.order == "vector_only":
        count = 3
    if count == 1:
        return [] if signal in fed else [signal]
    return [f"{signal}[{i}]" for i in range(count) if f"{signal}[{i}]" not in fed]


# -- resolution at bundle time ---------------------------------------------------------------


def quaternion_matrix(convention: QuaternionConvention, epoch: datetime) -> np.ndarray:
    """The 4 x 4 map from the reported components to the Euler parameters of [BN].

    ``vector_only`` components are ``(x, y, z, w)`` once the scalar is rebuilt, as
    ``scalar_last``. With ``s`` the sign that turns the reported quaternion into the Euler
    parameters of [B R] (Schaub & Junkins' convention: Hamilton body-to-reference and JPL
    reference-to-body are those already), ``b_BN = b_RN (x) b_BR`` (Hamilton product), R
    being the declared frame and N the twin's inertial frame (J2000).
    """
    from schemas.frames import frame_to_j2000

    perm = np.zeros((4, 4))
    order = (0, 1, 2, 3) if convention.order == "scalar_first" else (3, 0, 1, 2)
    for i, j in enumerate(order):
        perm[i, j] = 1.0
    same = (convention.product == "hamilton") == (convention.direction == "body_to_reference")
    sign = np.diag([1.0, 1.0, 1.0, 1.0] if same else [1.0, -1.0, -1.0, -1.0])
    RN = frame_to_j2000(convention.frame, epoch).T  # [R N] = [N R]^T
    return left_product(euler_parameters(RN)) @ sign @ perm


def left_product(p: np.ndarray) -> np.ndarray:
    """The matrix of ``q -> p (x) q`` (Hamilton product, scalar first)."""
    p0, p1, p2, p3 = p
    return np.array([[p0, -p1, -p2, -p3], [p1, p0, -p3, p2], [p2, p3, p0, -p1], [p3, -p2, p1, p0]])


def euler_parameters(dcm: np.ndarray) -> np.ndarray:
    """Euler parameters (scalar first, ``b0 >= 0``) of a DCM (Sheppard's method, Schaub &
    Junkins eq. 3.94-3.95)."""
    tr = np.trace(dcm)
    squares = 0.25 * np.array([1 + tr, 1 + 2 * dcm[0, 0] - tr, 1 + 2 * dcm[1, 1] - tr,
                               1 + 2 * dcm[2, 2] - tr])
    k = int(np.argmax(squares))
    b = np.empty(4)
    b[k] = np.sqrt(squares[k])
    d = dcm
    pairs = {
        (0, 1): (d[1, 2] - d[2, 1]) / 4, (0, 2): (d[2, 0] - d[0, 2]) / 4, (0, 3): (d[0, 1] - d[1, 0]) / 4,
        (1, 2): (d[0, 1] + d[1, 0]) / 4, (3, 1): (d[2, 0] + d[0, 2]) / 4, (2, 3): (d[1, 2] + d[2, 1]) / 4,
    }
    for (i, j), v in pairs.items():
        if i == k:
            b[j] = v / b[k]
        elif j == k:
            b[i] = v / b[k]
    return b if b[0] >= 0 else -b


def mission_epoch(mission: MissionConfig) -> datetime:
    return mission.orbit.epoch_utc


def clock_offset_s(clock: Clock, mission_epoch_utc: datetime) -> float:
    """[s] Mission time (UTC seconds since the mission epoch) at the clock's zero, with
    TAI - UTC taken from the shipped leap-second table at the mission epoch.

    Raises:
        UnitError: the mission epoch is past the table's validity, for a TAI or GPS clock.
    """
    from schemas.leap_seconds import TAI_MINUS_GPS, VALID_UNTIL, tai_minus_utc

    if clock.system == "uptime":
        epoch = clock.epoch or mission_epoch_utc
    elif clock.system == "gps":
        epoch = clock.epoch or GPS_EPOCH
    else:
        epoch = clock.epoch  # validated: utc and tai clocks give theirs
    assert epoch is not None
    offset = (epoch - mission_epoch_utc).total_seconds()
    if clock.system in ("tai", "gps"):
        if mission_epoch_utc > VALID_UNTIL:
            raise UnitError(
                f"telemetry.clock: the leap-second table holds until {VALID_UNTIL.date()}, the "
                f"mission epoch is {mission_epoch_utc.date()}; update schemas/leap_seconds.py"
            )
        lead = tai_minus_utc(mission_epoch_utc) - (TAI_MINUS_GPS if clock.system == "gps" else 0)
        offset -= lead
    return offset


def _clock_unit(tel: Telemetry, signal: str) -> str:
    return tel.clock.scale if tel.clock is not None and signal == "time" else ""


def translator_config(mission: MissionConfig) -> TranslatorConfig:
    """The onboard translator's config: every unit, conversion and convention resolved."""
    tel = mission.telemetry
    epoch = mission_epoch(mission)
    columns = []
    for column, spec in tel.columns.items():
        signal = spec.feeds.replace(" ", "")
        if tel.clock is not None and signal == "time":
            factor, si_offset = SCALES[tel.clock.scale], 0.0
        else:
            factor, si_offset = unit_affine(spec.unit, spec.quantity)
        lo, hi = spec.valid_range if spec.valid_range is not None else (None, None)
        scale, offset = spec.raw_affine
        threshold = spec.threshold
        columns.append(TranslatorColumn(
            column=column,
            signal=signal,
            unit=spec.unit if not (tel.clock is not None and signal == "time") else tel.clock.scale,
            si_factor=factor,
            valid_min=None if lo is None else lo * factor + si_offset,
            valid_max=None if hi is None else hi * factor + si_offset,
            unit_spellings=unit_spellings(spec.unit or _clock_unit(tel, signal), spec.quantity),
            quantity=spec.quantity if signal in CARRIED else "",
            si_offset=si_offset,
            decode=spec.decode or "",
            scale=scale,
            offset=offset,
            states={repr(float(k)): v for k, v in (spec.states or {}).items()},
            threshold=None if threshold is None else threshold.at,
            above="" if threshold is None else threshold.above,
            below="" if threshold is None else threshold.below,
            sign=0.0 if spec.sign is None else (1.0 if spec.sign == "charging_positive" else -1.0),
            voids=tuple(v.replace(" ", "") for v in spec.voids),
            max_age_s=spec.max_age,
        ))
    quaternion = None
    if tel.attitude is not None:
        q = tel.attitude.quaternion
        quaternion = QuaternionConfig(order=q.order, matrix=tuple(quaternion_matrix(q, epoch).ravel()),
                                      norm_tolerance=q.norm_tolerance)
    mounting: dict[str, tuple[float, ...]] = {}
    for group in MOUNTED:
        rot = getattr(tel.mounting, group)
        if rot is None:
            continue
        m = np.array(rot, dtype=float) if group == "wheels" else rot.matrix
        if not np.array_equal(m, np.eye(len(m))):
            mounting[group] = tuple(float(x) for x in m.ravel())
    clock = None
    if tel.clock is not None:
        clock = ClockConfig(system=tel.clock.system, offset_s=clock_offset_s(tel.clock, epoch),
                            uptime=tel.clock.system == "uptime", source=tel.clock.source)
    fed = {c.signal.split("[")[0] for c in columns}
    return TranslatorConfig(
        columns=tuple(columns),
        n_wheels=len(mission.reaction_wheels),
        wheel_max_speed_rad_s=tuple(w.max_speed for w in mission.reaction_wheels),
        battery_capacity_J=mission.battery.capacity,
        battery_soc=mission.battery.soc_curve,
        battery_ocv_V=mission.battery.ocv_curve,
        battery_internal_resistance_ohm=mission.battery.internal_resistance,
        battery_nominal_voltage_V=(mission.battery.nominal_voltage
                                   if "battery_charge_remaining" in fed else None),
        quaternion=quaternion,
        mounting=mounting,
        clock=clock,
    )
