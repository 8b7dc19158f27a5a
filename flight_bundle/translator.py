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

from schemas.errors import TelemetryError
from schemas.specs import ObservationSpec
from schemas.telemetry import SIGNALS, TranslatorConfig

#: Key of the optional units header inside a record: {column: unit}.
UNITS_KEY = "units"
#: How far (as a fraction of the curve's span) the corrected OCV may fall outside the curve
#: before the record is refused rather than clipped to empty or full.
OCV_MARGIN = 0.05


@dataclass(frozen=True)
class Translation:
    """One translated record.

    Attributes:
        time_s: [s] The record's time (its ``time`` column), or None without one.
        observation: The policy input, in the observation spec's order.
        telemetry: Every configured column's value as received (before unit conversion).
        signals: [SI] Every signal the columns carry.
    """

    time_s: float | None
    observation: np.ndarray
    telemetry: dict[str, float]
    signals: dict[str, np.ndarray]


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
        """[V] The open-circuit voltage of every row: ``V - dir * |I| * R``."""
        V = signals["battery_voltage"][0]
        current = np.abs(signals["battery_current"][0])
        direction = signals["battery_current_direction"][0]
        return V - np.copysign(1.0, direction) * current * self.config.battery_internal_resistance_ohm

    def charges_by_count(self, signals: Mapping[str, np.ndarray]) -> bool:
        """True when the charge comes from a reported charge, not the battery's voltage and current."""
        return "battery_charge" in signals and not (
            "battery_voltage" in signals and "battery_current" in signals)

    def _dcm(self, s: Mapping[str, np.ndarray]) -> list[np.ndarray]:
        if "attitude_rpy" in s:
            return dcm_from_rpy_columns(*s["attitude_rpy"])
        return dcm_from_mrp_columns(short_mrp_columns(s["sigma_BN"]))

    def _sigma(self, s: Mapping[str, np.ndarray]) -> np.ndarray | list[np.ndarray]:
        if "attitude_rpy" in s:
            return mrp_from_rpy_columns(s["attitude_rpy"])
        return short_mrp_columns(s["sigma_BN"])

    def _charge(self, s: Mapping[str, np.ndarray]) -> np.ndarray:
        if self.charges_by_count(s):
            return s["battery_charge"][0] / self.config.battery_capacity_J
        ocv = self.ocv(s)
        return np.where(np.isfinite(ocv), np.interp(ocv, self._ocv, self._soc), np.nan)


_FEATURES = {
    "BN": lambda d, s: d._dcm(s),
    "sigma_BN": lambda d, s: d._sigma(s),
    "omega_BN_B": lambda d, s: s["omega_BN_B"],
    "r_BN_N": lambda d, s: s["r_BN_N"],
    "v_BN_N": lambda d, s: s["v_BN_N"],
    "battery_charge_fraction": lambda d, s: d._charge(s),
    "wheel_speed_fraction": lambda d, s: (s["wheel_speed"].T / d._wmax).T,
    "sun_B": lambda d, s: s["sun_B"],
    "eclipse": lambda d, s: s["eclipse"],
    "orbit_phase": lambda d, s: orbit_phase_columns(s["r_BN_N"], s["v_BN_N"]),
}


class Translator:
    """Turns telemetry records into the policy's observation vector.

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
            name, _, rest = col.signal.partition("[")
            count = SIGNALS[name][1] or config.n_wheels
            self._slots[col.signal] = (name, int(rest[:-1]) if rest else 0, count)
        self._have = {c.signal.split("[")[0] for c in config.columns}
        self.derivation = Derivation(config, spec)
        self._have_features = {feature for feature, _ in self.derivation.features}
        for feature in self._have_features:
            self._check_feature(feature)
        self._ocv = self.derivation._ocv

    def _check_feature(self, feature: str) -> None:
        needs = {
            "BN": [("attitude_rpy",), ("sigma_BN",)],
            "sigma_BN": [("attitude_rpy",), ("sigma_BN",)],
            "battery_charge_fraction": [
                ("battery_voltage", "battery_current", "battery_current_direction"),
                ("battery_charge",),
            ],
            "wheel_speed_fraction": [("wheel_speed",)],
            "orbit_phase": [("r_BN_N", "v_BN_N")],
        }.get(feature, [(feature,)])
        if feature not in _FEATURES:
            raise TelemetryError(
                f"translator: feature {feature!r}: the onboard translator cannot derive it; "
                f"derivable: {sorted(_FEATURES)}"
            )
        if not any(all(s in self._have for s in opt) for opt in needs):
            need = " or ".join("+".join(o) for o in needs)
            raise TelemetryError(f"translator: feature {feature!r} needs telemetry for {need}")

    # -- per record -------------------------------------------------------------------------

    def translate(self, record: Mapping[str, Any]) -> Translation:
        """Translate one record (a mapping of column -> value, optional ``units`` header).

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
        missing = []
        for col in self._columns:
            if col.column not in record:
                missing.append(col)
                continue
            raw = record[col.column]
            try:
                value = float(raw)
            except (TypeError, ValueError):
                problems.append(
                    f"column {col.column!r} ({col.signal}): expected a number in "
                    f"{col.unit or 'dimensionless'}, got {raw!r}"
                )
                continue
            if not math.isfinite(value):
                problems.append(f"column {col.column!r} ({col.signal}): value {raw!r} is not finite")
                continue
            if units is not None and col.column in units:
                said = _norm_unit(units[col.column])
                if said != self._units[col.column]:
                    problems.append(
                        f"column {col.column!r} ({col.signal}): the record says its unit is "
                        f"{units[col.column]!r}, the bundle expects {col.unit or 'dimensionless'!r}"
                        "; fix the bus computer's units or rebuild the bundle's telemetry map"
                    )
                    continue
            si = value * col.si_factor
            if (col.valid_min is not None and si < col.valid_min) or (
                col.valid_max is not None and si > col.valid_max
            ):
                lo = "-inf" if col.valid_min is None else f"{col.valid_min / col.si_factor:g}"
                hi = "inf" if col.valid_max is None else f"{col.valid_max / col.si_factor:g}"
                problems.append(
                    f"column {col.column!r} ({col.signal}): {value:g} {col.unit} is outside the "
                    f"valid range [{lo}, {hi}] {col.unit} (wrong unit or a failed sensor?)"
                )
                continue
            telemetry[col.column] = value
            self._put(signals, col.signal, si)
        if missing:
            known = {c.column for c in self._columns} | {UNITS_KEY}
            unexpected = [k for k in record if k not in known]
            for col in missing:
                close = difflib.get_close_matches(col.column, unexpected, n=1, cutoff=0.6)
                hint = f"; the record has {close[0]!r} instead (renamed?)" if close else ""
                problems.append(
                    f"column {col.column!r} ({col.signal}, {col.unit or 'dimensionless'}): "
                    f"missing from the record{hint}"
                )
        if problems:
            raise TelemetryError("telemetry: " + "; ".join(problems))
        if "battery_charge_fraction" in self._have_features and not self.derivation.charges_by_count(signals):
            self._check_battery(signals)
        observation = self.derivation.observation(signals)
        if not np.all(np.isfinite(observation)):
            bad = [n for n, v in zip(self.spec.names, observation, strict=True) if not np.isfinite(v)]
            hint = ("; r_BN_N and v_BN_N are parallel: no orbit plane"
                    if any(n.startswith("orbit_phase") for n in bad) else "")
            raise TelemetryError(f"telemetry: derived observation {bad} is not finite{hint}")
        time = signals.get("time")
        return Translation(
            time_s=None if time is None else float(time[0]),
            observation=observation,
            telemetry=telemetry,
            signals=signals,
        )

    def _put(self, signals: dict[str, np.ndarray], signal: str, si: float) -> None:
        name, index, count = self._slots[signal]
        if name not in signals:
            signals[name] = np.full(count, np.nan)
        signals[name][index] = si

    def _check_battery(self, signals: Mapping[str, np.ndarray]) -> None:
        """Refuse a current direction that is neither +1 nor -1 while current flows, and an
        open-circuit voltage outside the battery's curve (a unit error, not an empty battery)."""
        V = float(signals["battery_voltage"][0])
        current = abs(float(signals["battery_current"][0]))
        direction = float(signals["battery_current_direction"][0])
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
