"""The telemetry section, checked across the mission and resolved when a bundle is built.

:func:`telemetry_problems` is the mission-wide check ``pipeline check`` runs over the
:mod:`schemas.conversions` models; :func:`translator_config` resolves every unit (unyt),
conversion, quaternion convention (one 4 x 4 map, the TEME rotation at the mission epoch),
mounting and clock (the leap-second table) into the onboard translator's plain numbers.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any

import numpy as np

from schemas.conversions import (
    GPS_EPOCH,
    QUATERNION_ORDERS,
    SCALES,
    Clock,
    QuaternionConvention,
    Telemetry,
)
from schemas.errors import UnitError
from schemas.quantity import unit_affine, unit_spellings
from schemas.telemetry import (
    CARRIED,
    MOUNTED,
    SIGNALS,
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
