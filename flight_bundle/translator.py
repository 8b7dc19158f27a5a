"""The onboard telemetry translator: named columns in, the policy's observation out.

A telemetry record is a mapping of column name -> value (a dict, a CSV row, a JSON object).
Columns are matched by name, never by position. Each column is converted to SI with the factor
resolved (and checked with unyt) when the bundle was built, checked against its valid range,
and the observation features are derived from the signals as onboard software would:

* ``sigma_BN`` / ``BN``: the attitude matrix [BN] = R1(roll) R2(pitch) R3(yaw) from the
  estimated 3-2-1 Euler angles, then the MRPs of [BN] (the set with ``|sigma| <= 1``);
* ``battery_charge_fraction``: from the terminal voltage, corrected for the drop over the
  internal resistance, ``OCV = V - dir * |I| * R``, then the inverse of the OCV curve; or
  from a reported charge (coulomb counting done by the EPS) divided by the capacity;
* ``wheel_speed_fraction``: each wheel's speed over its speed limit;
* ``orbit_phase``: (cos, sin) of the argument of latitude from position and velocity;
* rates, position, velocity, Sun vector and eclipse flag pass through in SI.

Each observation component is then divided by its scale. Anything wrong (a missing or renamed
column, a unit header that disagrees, a value out of range or not finite) raises a
:class:`TelemetryError` that lists every problem; it never guesses.

The arithmetic is :class:`Derivation`, written over arrays of records (every signal ``k x
rows``): the onboard cycle runs it on one record, and the downlink runs it on a window of
quantised telemetry to re-derive the observation it sends as a residual
(:mod:`flight_bundle.downlink.derive`), so both ends compute the same bits from one copy.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from flight_bundle.conversions import (
    Clock,
    ColumnError,
    Decoding,
    map_state,
    mrp_from_quaternion,
    mrp_from_quaternion_columns,
    quaternion_problem,
    state_table,
)
from schemas.errors import TelemetryError
from schemas.specs import ObservationSpec
from schemas.telemetry import MOUNTED, SIGNALS, TranslatorColumn, TranslatorConfig

#: Key of the optional units header inside a record: {column: unit}.
UNITS_KEY = "units"
#: Units header entries a raw-count column may carry (normalised): none of its own.
RAW_UNITS = frozenset(("", "1", "dimensionless", "count", "counts"))
#: How far (as a fraction of the curve's span) the corrected OCV may fall outside the curve
#: before the record is refused rather than clipped to empty or full.
OCV_MARGIN = 0.05


@dataclass(frozen=True)
class Translation:
    """One translated record.

    Attributes:
        time_s: [s] The record's time (its ``time`` column), or None without one.
        observation: The policy input, in the observation spec's order.
        telemetry: Every column the record carries, in its declared unit (after integer
            decoding, scale and offset; a state column's raw code), housekeeping included.
        signals: [SI] Every signal the columns carry (sensor frames; held values included).
        notes: What the record should say about itself (an uptime reset).
    """

    time_s: float | None
    observation: np.ndarray
    telemetry: dict[str, float]
    signals: dict[str, np.ndarray]
    notes: tuple[str, ...] = ()


#: Unit strings already normalised: records repeat the same few, every cycle.
_NORMALISED: dict[str, str] = {}


def _norm_unit(unit: object) -> str:
    """A unit string without spaces and with ``**`` for powers (cached for strings)."""
    if not isinstance(unit, str):
        return "".join(str(unit).split()).replace("^", "**")
    hit = _NORMALISED.get(unit)
    if hit is None:
        if len(_NORMALISED) >= 1024:  # a hostile stream of unit strings must not grow it
            _NORMALISED.clear()
        hit = _NORMALISED[unit] = "".join(unit.split()).replace("^", "**")
    return hit


def dcm_from_rpy_columns(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> list[np.ndarray]:
    """The nine entries of [BN] = R1(roll) R2(pitch) R3(yaw), row-major, from angle arrays [rad]
    (Schaub & Junkins, 3-2-1 set)."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    return [cp * cy, cp * sy, -sp,
            sr * sp * cy - cr * sy, sr * sp * sy + cr * cy, sr * cp,
            cr * sp * cy + sr * sy, cr * sp * sy - sr * cy, cr * cp]


def mrp_from_rpy_columns(rpy: np.ndarray) -> list[np.ndarray]:
    """The three MRPs (``|sigma| <= 1``) of 3-2-1 Euler angles [rad], ``rpy`` = (roll, pitch,
    yaw) as ``3 x rows`` (or ``3`` for one record).

    Through the Euler parameters of the half angles (Schaub & Junkins eq. 3.93): the attitude
    of ``mrp_from_dcm(dcm_from_rpy(...))`` to rounding, in fewer array passes.
    """
    half = 0.5 * np.asarray(rpy)
    c, s = np.cos(half), np.sin(half)
    cr, cp, cy, sr, sp, sy = c[0], c[1], c[2], s[0], s[1], s[2]
    cpcy, spsy, cpsy, spcy = cp * cy, sp * sy, cp * sy, sp * cy
    b0 = cr * cpcy + sr * spsy
    den = np.where(b0 < 0, -1.0, 1.0) / (1.0 + np.abs(b0))
    return [(sr * cpcy - cr * spsy) * den, (cr * spcy + sr * cpsy) * den,
            (cr * cpsy - sr * spcy) * den]


def short_mrp_columns(sigma: np.ndarray) -> np.ndarray:
    """``3 x rows`` MRPs switched to the shadow set where ``|sigma| > 1``."""
    s2 = (sigma * sigma).sum(axis=0)
    return np.where(s2 > 1.0, -sigma / s2, sigma)


def dcm_from_mrp_columns(sigma: np.ndarray) -> list[np.ndarray]:
    """The nine entries of [BN], row-major, from ``3 x rows`` MRPs (Schaub & Junkins eq. 3.147)."""
    s0, s1, s2 = sigma
    q = s0 * s0 + s1 * s1 + s2 * s2
    d = (1.0 + q) ** 2
    a = 4.0 * (1.0 - q)
    # [BN] = I + (8 [s~]^2 - 4 (1 - q) [s~]) / (1 + q)^2, [s~]^2 = s s^T - q I
    return [1.0 + 8.0 * (s0 * s0 - q) / d, (8.0 * s0 * s1 + a * s2) / d, (8.0 * s0 * s2 - a * s1) / d,
            (8.0 * s1 * s0 - a * s2) / d, 1.0 + 8.0 * (s1 * s1 - q) / d, (8.0 * s1 * s2 + a * s0) / d,
            (8.0 * s2 * s0 + a * s1) / d, (8.0 * s2 * s1 - a * s0) / d, 1.0 + 8.0 * (s2 * s2 - q) / d]


def orbit_phase_columns(r_N: np.ndarray, v_N: np.ndarray) -> np.ndarray:
    """``(cos u, sin u)`` of the argument of latitude ``u`` from inertial position and velocity
    (``3 x rows`` each, or ``3`` for one record); NaN where they are parallel (no orbit plane).

    ``u`` is measured from the ascending node (``z x h``) in the orbit plane; for an equatorial
    orbit, where the node is undefined, from the inertial x axis.
    """
    r0, r1, r2 = r_N
    v0, v1, v2 = v_N
    h0, h1, h2 = r1 * v2 - r2 * v1, r2 * v0 - r0 * v2, r0 * v1 - r1 * v0
    h_norm = np.sqrt(h0 * h0 + h1 * h1 + h2 * h2)
    n_norm = np.sqrt(h0 * h0 + h1 * h1)  # |z x h|, the node (-h1, h0, 0)
    inclined = n_norm > 1e-12 * h_norm
    with np.errstate(invalid="ignore", divide="ignore"):  # no plane, no node: NaN, then masked
        n0 = np.where(inclined, -h1 / n_norm, 1.0)
        n1 = np.where(inclined, h0 / n_norm, 0.0)
        # node x r = (n1 r2, -n0 r2, n0 r1 - n1 r0), projected on h / |h|
        y = (h0 * n1 * r2 - h1 * n0 * r2 + h2 * (n0 * r1 - n1 * r0)) / h_norm
    u = np.arctan2(y, n0 * r0 + n1 * r1)
    return np.where(h_norm > 0, np.stack([np.cos(u), np.sin(u)]), np.nan)


def dcm_from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """[BN] = R1(roll) R2(pitch) R3(yaw), angles in rad (Schaub & Junkins, 3-2-1 set)."""
    return np.array(dcm_from_rpy_columns(roll, pitch, yaw), dtype=float).reshape(3, 3)


def rpy_from_dcm(BN: np.ndarray) -> tuple[float, float, float]:
    """The 3-2-1 Euler angles (roll, pitch, yaw) [rad] of [BN]; inverse of :func:`dcm_from_rpy`."""
    yaw = math.atan2(BN[0, 1], BN[0, 0])
    pitch = -math.asin(max(-1.0, min(1.0, BN[0, 2])))
    roll = math.atan2(BN[1, 2], BN[2, 2])
    return roll, pitch, yaw


class Derivation:
    """The observation's arithmetic over arrays of records: SI signals -> normalised observation.

    Each signal is ``k x rows`` (``signals["attitude_rpy"]`` is ``3 x rows`` [rad]); a feature
    whose signals are absent is NaN, and so is a row a formula cannot derive (a non-finite
    input, parallel position and velocity). No checks: :class:`Translator` checks a record
    before it derives.

    Args:
        config: The translator config (battery curve and resistance, wheel limits).
        spec: The observation spec (features, their order and scales).
    """

    def __init__(self, config: TranslatorConfig, spec: ObservationSpec):
        self.config = config
        self.spec = spec
        self.features: list[tuple[str, slice]] = []
        for comp in spec.components:
            if not self.features or self.features[-1][0] != comp.feature:
                self.features.append((comp.feature, spec.feature_slice(comp.feature)))
        self._scales = np.array([c.scale for c in spec.components], dtype=np.float64)
        self._scaled = np.flatnonzero(self._scales != 1.0)  # x / 1.0 is x: skip those rows
        self._ocv = np.asarray(config.battery_ocv_V, dtype=np.float64)
        self._soc = np.asarray(config.battery_soc, dtype=np.float64)
        self._wmax = np.asarray(config.wheel_max_speed_rad_s, dtype=np.float64)
        # sensor mountings by signal ([B S], or the wheel channels' map), identity left out
        self._mount = {MOUNTED[group]: np.asarray(m, dtype=np.float64).reshape(
            int(round(len(m) ** 0.5)), -1) for group, m in config.mounting.items()}
        q = config.quaternion
        self._qmatrix = None if q is None else np.asarray(q.matrix, dtype=np.float64).reshape(4, 4)
        self._vector_only = q is not None and q.order == "vector_only"
        self._qrows = None if q is None else [list(q.matrix[4 * i: 4 * i + 4]) for i in range(4)]
        self._current_sign = next(
            (c.sign for c in config.columns if c.signal == "battery_current" and c.sign), 0.0)
        self.sources = feature_sources(config)

    def observation(self, signals: Mapping[str, np.ndarray], rows: int | None = None) -> np.ndarray:
        """``observation components x rows``, each divided by its scale; with ``rows`` None, one
        record whose signals are ``k`` vectors (the onboard cycle: scalar arithmetic).

        ``signals`` may compute a signal when it is first read (a mapping whose ``in`` says
        whether the telemetry carries it).
        """
        out = np.empty(self.spec.size if rows is None else (self.spec.size, rows))
        if rows is None:  # one checked record: nothing to hide
            self._fill(out, signals)
            out /= self._scales
            return out
        with np.errstate(all="ignore"):  # NaN and inf of underivable rows are results
            self._fill(out, signals)
            for i in self._scaled:  # row by row: in place, no gather of the scaled rows
                out[i] /= self._scales[i]
        return out

    def _fill(self, out: np.ndarray, signals: Mapping[str, np.ndarray]) -> None:
        for feature, where in self.features:
            try:
                value = _FEATURES[feature](self, signals)
            except KeyError:  # the signals this feature needs are not in the telemetry
                out[where] = np.nan
                continue
            if isinstance(value, list):  # rows of a feature, written in place (no stack)
                for k, row in zip(range(where.start, where.stop), value, strict=True):
                    out[k] = row
            else:
                out[where] = value

    def ocv(self, signals: Mapping[str, np.ndarray]) -> np.ndarray:
        """[V] The open-circuit voltage of every row: ``V - dir * |I| * R`` (a signed current:
        ``V - sign * I * R``, ``sign`` +1 when a positive current charges)."""
        V = signals["battery_voltage"][0]
        R = self.config.battery_internal_resistance_ohm
        if self._current_sign:
            return V - self._current_sign * signals["battery_current"][0] * R
        current = np.abs(signals["battery_current"][0])
        direction = signals["battery_current_direction"][0]
        return V - np.copysign(1.0, direction) * current * R

    @property
    def battery_source(self) -> str:
        """Where the charge fraction comes from: ``battery_soc``, ``battery_charge_remaining``,
        ``battery_voltage`` (with the current) or ``battery_charge`` (none: not observed)."""
        return self.sources.get("battery_charge_fraction", ("",))[0]

    def _mounted(self, s: Mapping[str, np.ndarray], name: str) -> np.ndarray:
        value = s[name]
        m = self._mount.get(name)
        return value if m is None else m @ value

    def _sigma_columns(self, s: Mapping[str, np.ndarray]) -> np.ndarray | list[np.ndarray]:
        source = self.sources.get("sigma_BN", self.sources.get("BN", ("",)))[0]
        if source == "attitude_rpy":
            return mrp_from_rpy_columns(s["attitude_rpy"])
        if source == "quaternion":
            q = s["quaternion"]
            if q.ndim == 1:  # one record: scalar arithmetic, no array passes
                return mrp_from_quaternion(q.tolist(), self._qrows, self._vector_only)
            return mrp_from_quaternion_columns(q, self._qmatrix, self._vector_only)
        return short_mrp_columns(s["sigma_BN"])

    def _dcm(self, s: Mapping[str, np.ndarray]) -> list[np.ndarray]:
        if self.sources["BN"][0] == "attitude_rpy":
            return dcm_from_rpy_columns(*s["attitude_rpy"])
        return dcm_from_mrp_columns(np.asarray(self._sigma_columns(s)))

    def _sigma(self, s: Mapping[str, np.ndarray]) -> np.ndarray | list[np.ndarray]:
        return self._sigma_columns(s)

    def _charge(self, s: Mapping[str, np.ndarray]) -> np.ndarray:
        source = self.battery_source
        if source == "battery_soc":
            return s["battery_soc"][0]
        if source == "battery_charge_remaining":
            energy = s["battery_charge_remaining"][0] * (self.config.battery_nominal_voltage_V or np.nan)
            return energy / self.config.battery_capacity_J
        if source == "battery_charge":
            return s["battery_charge"][0] / self.config.battery_capacity_J
        ocv = self.ocv(s)
        return np.where(np.isfinite(ocv), np.interp(ocv, self._ocv, self._soc), np.nan)


def feature_sources(config: TranslatorConfig) -> dict[str, tuple[str, ...]]:
    """Per derivable feature, the signals it is derived from with this config (the first
    alternative the columns feed; an EPS's own state of charge before the voltage curve)."""
    fed = {c.signal.split("[")[0] for c in config.columns if not c.carried}
    signed = any(c.signal == "battery_current" and c.sign for c in config.columns)
    current = ("battery_voltage", "battery_current") + (() if signed else ("battery_current_direction",))
    options = {
        "BN": [("attitude_rpy",), ("sigma_BN",), ("quaternion",)],
        "sigma_BN": [("attitude_rpy",), ("sigma_BN",), ("quaternion",)],
        "battery_charge_fraction": [("battery_soc",), ("battery_charge_remaining",), current,
                                    ("battery_charge",)],
        "wheel_speed_fraction": [("wheel_speed",)],
        "orbit_phase": [("r_BN_N", "v_BN_N")],
    }
    out = {}
    for feature in _FEATURES:
        for option in options.get(feature, [(feature,)]):
            if all(sig in fed for sig in option):
                out[feature] = option
                break
    return out


_FEATURES = {
    "BN": lambda d, s: d._dcm(s),
    "sigma_BN": lambda d, s: d._sigma(s),
    "omega_BN_B": lambda d, s: d._mounted(s, "omega_BN_B"),
    "r_BN_N": lambda d, s: s["r_BN_N"],
    "v_BN_N": lambda d, s: s["v_BN_N"],
    "battery_charge_fraction": lambda d, s: d._charge(s),
    "wheel_speed_fraction": lambda d, s: (d._mounted(s, "wheel_speed").T / d._wmax).T,
    "sun_B": lambda d, s: d._mounted(s, "sun_B"),
    "eclipse": lambda d, s: s["eclipse"],
    "orbit_phase": lambda d, s: orbit_phase_columns(s["r_BN_N"], s["v_BN_N"]),
}


@dataclass(frozen=True)
class _Plan:
    """One column as the cycle reads it: the bundle's numbers, looked up once."""

    col: TranslatorColumn
    kind: str  # "signal", "housekeeping", "validity" or "time"
    decode: Decoding | None
    affine: bool  # a scale or offset to apply
    states: dict[float, float | None] | None  # a mapped column's code -> value
    needed: bool  # the policy's observation reads its signal
    # the plain path's numbers: a number in the column's unit times a factor, range-checked
    column: str = ""
    plain: bool = False
    factor: float = 1.0
    vmin: float = -math.inf
    vmax: float = math.inf
    base: str = ""
    index: int = 0
    count: int = 0
    max_age: bool = False
    unit: str = ""
    norm_unit: str = ""


class Translator:
    """Turns telemetry records into the policy's observation vector.

    Stateful across records: it keeps the latest value of each column that may be absent
    (``max_age``) with its time, and the clock's boot time (uptime resets).

    Args:
        config: The translator config from the bundle (columns, SI factors, ranges, battery).
        spec: The observation spec the policy was trained on.

    Raises:
        TelemetryError: the config cannot produce a feature of the spec (a bundle defect).
    """

    def __init__(self, config: TranslatorConfig, spec: ObservationSpec):
        self.config = config
        self.spec = spec
        self._columns = config.columns
        self._units = {col.column: _norm_unit(col.unit) for col in config.columns}
        self._slots: dict[str, tuple[str, int, int]] = {}  # signal -> (name, index, components)
        for col in config.columns:
            if col.carried:
                continue
            name, _, rest = col.signal.partition("[")
            count = SIGNALS[name][1] or config.n_wheels
            self._slots[col.signal] = (name, int(rest[:-1]) if rest else 0, count)
        self._have = {c.signal.split("[")[0] for c in config.columns if not c.carried}
        self.derivation = Derivation(config, spec)
        self._have_features = {feature for feature, _ in self.derivation.features}
        for feature in self._have_features:
            self._check_feature(feature)
        self._ocv = self.derivation._ocv
        self._needed = {sig for f in self._have_features for sig in self.derivation.sources.get(f, ())}
        if self.derivation.battery_source == "battery_voltage" and not self.derivation._current_sign:
            self._needed.add("battery_current_direction")
        self._plans = tuple(self._plan(col) for col in config.columns)
        self._quaternion = config.quaternion if "quaternion" in self._needed else None
        self._by_voltage = self.derivation.battery_source == "battery_voltage"
        self.clock = Clock(config.clock, next(
            (c.column for c in config.columns if c.signal == "time"), "time"))
        #: column -> (value as carried, SI value, mission time [s]) of the latest good value
        self.held: dict[str, tuple[float, float, float]] = {}

    def _plan(self, col: TranslatorColumn) -> _Plan:
        base = col.signal.split("[")[0]
        kind = col.signal if col.carried else ("time" if base == "time" else "signal")
        mapped = bool(col.states) or col.threshold is not None
        name, index, count = self._slots.get(col.signal, ("", 0, 0))
        return _Plan(
            col=col, kind=kind, decode=Decoding.of(col.decode),
            affine=col.scale != 1.0 or col.offset != 0.0,
            states=state_table(col) if mapped else None,
            needed=base in self._needed,
            column=col.column,
            plain=kind in ("signal", "time", "housekeeping") and not col.raw
            and not col.si_offset and col.signal != "gps_week",
            factor=col.si_factor,
            vmin=-math.inf if col.valid_min is None else col.valid_min,
            vmax=math.inf if col.valid_max is None else col.valid_max,
            base=name, index=index, count=count, max_age=col.max_age_s is not None,
            unit=col.unit, norm_unit=_norm_unit(col.unit),
        )

    def _check_feature(self, feature: str) -> None:
        if feature not in _FEATURES:
            raise TelemetryError(
                f"translator: feature {feature!r}: the onboard translator cannot derive it; "
                f"derivable: {sorted(_FEATURES)}"
            )
        if feature not in self.derivation.sources:
            raise TelemetryError(f"translator: feature {feature!r}: no telemetry column feeds "
                                 "the signals it is derived from")

    # -- per record -------------------------------------------------------------------------

    def translate(self, record: Mapping[str, Any]) -> Translation:
        """Translate one record (a mapping of column -> value, optional ``units`` header).

        A column the record lacks is taken from the latest value within its ``max_age``;
        a signal the policy needs that is stale, missing or void refuses the record.

        Raises:
            TelemetryError: every problem with the record, by column name.
        """
        if not isinstance(record, Mapping):
            raise TelemetryError(
                f"telemetry: expected a record of named columns, got {type(record).__name__}; "
                "columns are matched by name, never by position"
            )
        units = record.get(UNITS_KEY)
        if units is not None and not isinstance(units, Mapping):
            raise TelemetryError(
                f"telemetry: the {UNITS_KEY!r} header must map column -> unit, got {units!r}"
            )
        problems: list[str] = []
        telemetry: dict[str, float] = {}
        signals: dict[str, np.ndarray] = {}
        missing: list[_Plan] = []
        received: list[tuple[_Plan, float, float]] = []
        voids: dict[str, str] = {}  # signal or component -> why it is void
        counter: float | None = None
        week: float | None = None
        isfinite = math.isfinite
        for plan in self._plans:
            name = plan.column
            if name not in record:
                missing.append(plan)
                continue
            raw = record[name]
            if plan.plain:  # the common column: a number in its unit, in range (no call)
                try:
                    value = float(raw)
                except (TypeError, ValueError, OverflowError):
                    value = math.nan
                si = value * plan.factor
                said = None if units is None else units.get(name)
                if isfinite(si) and plan.vmin <= si <= plan.vmax and (
                        said is None or said == plan.unit or _norm_unit(said) == plan.norm_unit):
                    telemetry[name] = value
                    if plan.kind == "time":
                        counter = si
                    elif plan.kind == "housekeeping":
                        pass
                    else:
                        if plan.max_age:
                            received.append((plan, value, si))
                        arr = signals.get(plan.base)
                        if arr is None:
                            arr = signals[plan.base] = np.full(plan.count, np.nan)
                        arr[plan.index] = si
                    continue
            col = plan.col
            try:
                value, si = self._convert(plan, raw, units)
            except ColumnError as exc:
                problems.append(f"column {name!r} ({col.signal}): {exc}")
                continue
            telemetry[name] = value
            if plan.kind == "validity":
                if si == 0.0:
                    for target in col.voids:
                        voids[target] = f"voided by the flag {name!r}"
                continue
            if plan.kind == "housekeeping":
                continue
            if si is None:  # a state "unknown": the signal is void for this record
                voids[col.signal] = f"column {name!r} reads {raw!r} (unknown)"
                continue
            if plan.kind == "time":
                counter = si
                continue
            if col.signal == "gps_week":
                week = si
                continue
            if plan.max_age:
                received.append((plan, value, si))
            self._put(signals, col.signal, si)
        notes: list[str] = []
        time_s: float | None = None
        bad_values = bool(problems)  # a record with a bad value lends no value to later ones
        if counter is not None and not problems:
            time_s, note = self.clock.mission_time(counter, week)
            if note is not None:
                notes.append(note)
            signals["time"] = np.array([time_s])
        if missing:
            self._fill_missing(missing, record, time_s, signals, problems)
        if time_s is not None and not bad_values:
            for plan, value, si in received:
                self.held[plan.column] = (value, si, time_s)
        if voids:
            self._void(voids, signals, problems)
        if problems:
            raise TelemetryError("telemetry: " + "; ".join(problems))
        if self._quaternion is not None:
            self._check_quaternion(signals)
        if self._by_voltage:
            self._check_battery(signals)
        observation = self.derivation.observation(signals)
        if not np.all(np.isfinite(observation)):
            bad = [n for n, v in zip(self.spec.names, observation, strict=True) if not np.isfinite(v)]
            hint = ("; r_BN_N and v_BN_N are parallel: no orbit plane"
                    if any(n.startswith("orbit_phase") for n in bad) else "")
            raise TelemetryError(f"telemetry: derived observation {bad} is not finite{hint}")
        return Translation(
            time_s=time_s,
            observation=observation,
            telemetry=telemetry,
            signals=signals,
            notes=tuple(notes),
        )

    def _convert(self, plan: _Plan, raw: object, units: Mapping | None) -> tuple[float, float | None]:
        """(value as carried, SI value; None for an ``unknown`` state) of one column.

        Raises:
            ColumnError: the value is not a number, not an integer for its decoding, not a
                declared state, not finite, in another unit, or out of its valid range.
        """
        col = plan.col
        try:
            value = float(raw)  # type: ignore[arg-type]
        except (TypeError, ValueError, OverflowError):
            what = (f"scale {col.scale:g} and offset {col.offset:g} apply to a number"
                    if plan.affine else f"expected a number in {col.unit or 'dimensionless'}")
            raise ColumnError(f"{what}, got {raw!r}") from None
        if not math.isfinite(value):
            raise ColumnError(f"value {raw!r} is not finite")
        if plan.states is not None:
            return value, map_state(col, plan.states, value)
        if plan.decode is not None:
            value = plan.decode(value)
        if plan.affine:
            value = col.scale * value + col.offset
        if units is not None and col.column in units:
            said = _norm_unit(units[col.column])
            if col.raw:
                if said not in RAW_UNITS:
                    raise ColumnError(
                        f"the record says its unit is {units[col.column]!r}, but the column "
                        f"carries raw counts or codes (converted to {col.unit or 'dimensionless'} "
                        "by the bundle); give it no unit"
                    )
            elif said != self._units[col.column]:
                raise ColumnError(
                    f"the record says its unit is {units[col.column]!r}, the bundle expects "
                    f"{col.unit or 'dimensionless'!r}; fix the bus computer's units or rebuild "
                    "the bundle's telemetry map"
                )
        si = value * col.si_factor + col.si_offset
        if (col.valid_min is not None and si < col.valid_min) or (
            col.valid_max is not None and si > col.valid_max
        ):
            lo = "-inf" if col.valid_min is None else f"{(col.valid_min - col.si_offset) / col.si_factor:g}"
            hi = "inf" if col.valid_max is None else f"{(col.valid_max - col.si_offset) / col.si_factor:g}"
            raise ColumnError(
                f"{value:g} {col.unit} is outside the valid range [{lo}, {hi}] {col.unit} "
                "(wrong unit or a failed sensor?)"
            )
        return value, si

    def _fill_missing(self, missing: list[_Plan], record: Mapping[str, Any], time_s: float | None,
                      signals: dict[str, np.ndarray], problems: list[str]) -> None:
        """Columns the record lacks: the latest value within ``max_age``, else a problem (for a
        column without ``max_age``, or a stale signal the policy needs)."""
        required = [p for p in missing if p.col.max_age_s is None]
        for plan in missing:
            col = plan.col
            if col.max_age_s is None:
                continue
            held = self.held.get(col.column)
            if held is not None and time_s is not None and time_s - held[2] <= col.max_age_s:
                if plan.kind == "signal":
                    self._put(signals, col.signal, held[1])
                continue
            if not plan.needed:
                continue
            if held is None:
                problems.append(f"signal {col.signal} (column {col.column!r}) is missing: no "
                                "value received yet")
            elif time_s is None:
                problems.append(f"signal {col.signal} (column {col.column!r}): its latest value "
                                "cannot be aged without the record's time")
            else:
                problems.append(
                    f"signal {col.signal} (column {col.column!r}) is stale: its latest value is "
                    f"{time_s - held[2]:g} s old, max_age {col.max_age_s:g} s"
                )
        if required:
            known = {c.column for c in self._columns} | {UNITS_KEY}
            unexpected = [k for k in record if k not in known]
            for plan in required:
                col = plan.col
                close = difflib.get_close_matches(col.column, unexpected, n=1, cutoff=0.6)
                hint = f"; the record has {close[0]!r} instead (renamed?)" if close else ""
                problems.append(
                    f"column {col.column!r} ({col.signal}, {col.unit or 'dimensionless'}): "
                    f"missing from the record{hint}"
                )

    def _void(self, voids: dict[str, str], signals: dict[str, np.ndarray], problems: list[str]) -> None:
        """Drop void signals (and their held values); a void signal the policy needs refuses."""
        for target, why in voids.items():
            base = target.split("[")[0]
            for plan in self._plans:
                if plan.col.signal == target or plan.col.signal.split("[")[0] == target:
                    self.held.pop(plan.col.column, None)
            if base in signals:
                if "[" in target:
                    signals[base][self._slots[target][1]] = np.nan
                else:
                    del signals[base]
            if base in self._needed:
                problems.append(f"signal {target} is void: {why}")

    def _put(self, signals: dict[str, np.ndarray], signal: str, si: float) -> None:
        name, index, count = self._slots[signal]
        if name not in signals:
            signals[name] = np.full(count, np.nan)
        signals[name][index] = si

    def _check_quaternion(self, signals: Mapping[str, np.ndarray]) -> None:
        q = self._quaternion
        assert q is not None
        why = quaternion_problem(signals["quaternion"], q.order == "vector_only", q.norm_tolerance)
        if why is not None:
            cols = [p.col.column for p in self._plans if p.col.signal.startswith("quaternion[")]
            raise TelemetryError(f"telemetry: quaternion (columns {cols}): refused, {why}")

    def _check_battery(self, signals: Mapping[str, np.ndarray]) -> None:
        """Refuse a current direction that is neither +1 nor -1 while current flows, and an
        open-circuit voltage outside the battery's curve (a unit error, not an empty battery)."""
        V = float(signals["battery_voltage"][0])
        current = float(signals["battery_current"][0])
        if self.derivation._current_sign:
            direction = self.derivation._current_sign * math.copysign(1.0, current)
        else:
            direction = float(signals["battery_current_direction"][0])
        current = abs(current)
        if current > 0 and abs(abs(direction) - 1.0) > 1e-6:
            raise TelemetryError(
                f"telemetry: battery_current_direction: expected +1 (charging) or -1 "
                f"(discharging) while {current:g} A flows, got {direction:g}"
            )
        ocv = float(self.derivation.ocv(signals))
        lo, hi = self._ocv[0], self._ocv[-1]
        margin = OCV_MARGIN * (hi - lo)
        if ocv < lo - margin or ocv > hi + margin:
            raise TelemetryError(
                f"telemetry: battery: open-circuit voltage {ocv:.3f} V (from {V:.3f} V, "
                f"{current:.3f} A, direction {direction:+g}) is outside the battery's curve "
                f"[{lo:g}, {hi:g}] V; check the voltage and current columns' units"
            )
