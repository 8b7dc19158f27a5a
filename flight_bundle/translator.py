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


def _norm_unit(unit: str) -> str:
    return "".join(str(unit).split()).replace("^", "**")


def dcm_from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """[BN] = R1(roll) R2(pitch) R3(yaw), angles in rad (Schaub & Junkins, 3-2-1 set)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return np.array(
        [
            [cp * cy, cp * sy, -sp],
            [sr * sp * cy - cr * sy, sr * sp * sy + cr * cy, sr * cp],
            [cr * sp * cy + sr * sy, cr * sp * sy - sr * cy, cr * cp],
        ]
    )


def rpy_from_dcm(BN: np.ndarray) -> tuple[float, float, float]:
    """The 3-2-1 Euler angles (roll, pitch, yaw) [rad] of [BN]; inverse of :func:`dcm_from_rpy`."""
    yaw = math.atan2(BN[0, 1], BN[0, 0])
    pitch = -math.asin(max(-1.0, min(1.0, BN[0, 2])))
    roll = math.atan2(BN[1, 2], BN[2, 2])
    return roll, pitch, yaw


def mrp_from_dcm(BN: np.ndarray) -> np.ndarray:
    """MRPs of [BN] with ``|sigma| <= 1`` (Sheppard's method for the quaternion first)."""
    tr = BN[0, 0] + BN[1, 1] + BN[2, 2]
    b2 = np.array(
        [(1 + tr) / 4, (1 + 2 * BN[0, 0] - tr) / 4, (1 + 2 * BN[1, 1] - tr) / 4,
         (1 + 2 * BN[2, 2] - tr) / 4]
    )
    i = int(np.argmax(b2))
    q = np.empty(4)
    q[i] = math.sqrt(b2[i])
    if i == 0:
        q[1] = (BN[1, 2] - BN[2, 1]) / (4 * q[0])
        q[2] = (BN[2, 0] - BN[0, 2]) / (4 * q[0])
        q[3] = (BN[0, 1] - BN[1, 0]) / (4 * q[0])
    elif i == 1:
        q[0] = (BN[1, 2] - BN[2, 1]) / (4 * q[1])
        q[2] = (BN[0, 1] + BN[1, 0]) / (4 * q[1])
        q[3] = (BN[2, 0] + BN[0, 2]) / (4 * q[1])
    elif i == 2:
        q[0] = (BN[2, 0] - BN[0, 2]) / (4 * q[2])
        q[1] = (BN[0, 1] + BN[1, 0]) / (4 * q[2])
        q[3] = (BN[1, 2] + BN[2, 1]) / (4 * q[2])
    else:
        q[0] = (BN[0, 1] - BN[1, 0]) / (4 * q[3])
        q[1] = (BN[2, 0] + BN[0, 2]) / (4 * q[3])
        q[2] = (BN[1, 2] + BN[2, 1]) / (4 * q[3])
    if q[0] < 0:
        q = -q
    return q[1:] / (1 + q[0])


def dcm_from_mrp(sigma: np.ndarray) -> np.ndarray:
    """[BN] from MRPs (Schaub & Junkins eq. 3.147)."""
    s = np.asarray(sigma, dtype=float)
    s2 = float(s @ s)
    S = np.array([[0, -s[2], s[1]], [s[2], 0, -s[0]], [-s[1], s[0], 0]])
    return np.eye(3) + (8 * S @ S - 4 * (1 - s2) * S) / (1 + s2) ** 2


def short_mrp(sigma: np.ndarray) -> np.ndarray:
    """The MRP set with ``|sigma| <= 1`` (switch to the shadow set otherwise)."""
    s2 = float(sigma @ sigma)
    return -sigma / s2 if s2 > 1.0 else sigma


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
        self._slots: dict[str, tuple[str, int, int]] = {}  # signal -> (name, index, components)
        for col in config.columns:
            name, _, rest = col.signal.partition("[")
            count = SIGNALS[name][1] or config.n_wheels
            self._slots[col.signal] = (name, int(rest[:-1]) if rest else 0, count)
        self._have = {c.signal.split("[")[0] for c in config.columns}
        self._scales = np.array([c.scale for c in spec.components])
        self._features = []  # (feature name, slice into the observation)
        for comp in spec.components:
            if not self._features or self._features[-1][0] != comp.feature:
                self._features.append((comp.feature, spec.feature_slice(comp.feature)))
        for feature, _ in self._features:
            self._check_feature(feature)
        self._ocv = np.asarray(config.battery_ocv_V, dtype=float)
        self._soc = np.asarray(config.battery_soc, dtype=float)
        self._wmax = np.asarray(config.wheel_max_speed_rad_s, dtype=float)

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
        if feature not in _DERIVE:
            raise TelemetryError(
                f"translator: feature {feature!r}: the onboard translator cannot derive it; "
                f"derivable: {sorted(_DERIVE)}"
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
                if said != _norm_unit(col.unit):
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
        raw_obs = np.empty(self.spec.size)
        for feature, where in self._features:
            raw_obs[where] = _DERIVE[feature](self, signals)
        observation = raw_obs / self._scales
        if not np.all(np.isfinite(observation)):
            bad = [n for n, v in zip(self.spec.names, observation, strict=True) if not np.isfinite(v)]
            raise TelemetryError(f"telemetry: derived observation {bad} is not finite")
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

    # -- derived features -------------------------------------------------------------------

    def _dcm(self, signals: dict[str, np.ndarray]) -> np.ndarray:
        if "attitude_rpy" in signals:
            return dcm_from_rpy(*signals["attitude_rpy"])
        return dcm_from_mrp(short_mrp(signals["sigma_BN"]))

    def _sigma(self, signals: dict[str, np.ndarray]) -> np.ndarray:
        if "attitude_rpy" in signals:
            return mrp_from_dcm(dcm_from_rpy(*signals["attitude_rpy"]))
        return short_mrp(signals["sigma_BN"])

    def _charge_fraction(self, signals: dict[str, np.ndarray]) -> float:
        cap = self.config.battery_capacity_J
        if "battery_charge" in signals and not (
            "battery_voltage" in signals and "battery_current" in signals
        ):
            return float(signals["battery_charge"][0] / cap)
        V = float(signals["battery_voltage"][0])
        current = abs(float(signals["battery_current"][0]))
        direction = float(signals["battery_current_direction"][0])
        if current > 0 and abs(abs(direction) - 1.0) > 1e-6:
            raise TelemetryError(
                f"telemetry: battery_current_direction: expected +1 (charging) or -1 "
                f"(discharging) while {current:g} A flows, got {direction:g}"
            )
        ocv = V - math.copysign(1.0, direction) * current * self.config.battery_internal_resistance_ohm
        lo, hi = self._ocv[0], self._ocv[-1]
        margin = OCV_MARGIN * (hi - lo)
        if ocv < lo - margin or ocv > hi + margin:
            raise TelemetryError(
                f"telemetry: battery: open-circuit voltage {ocv:.3f} V (from {V:.3f} V, "
                f"{current:.3f} A, direction {direction:+g}) is outside the battery's curve "
                f"[{lo:g}, {hi:g}] V; check the voltage and current columns' units"
            )
        return float(np.interp(ocv, self._ocv, self._soc))

    def _wheels(self, signals: dict[str, np.ndarray]) -> np.ndarray:
        return signals["wheel_speed"] / self._wmax


def orbit_phase(r_N: np.ndarray, v_N: np.ndarray) -> np.ndarray:
    """``(cos u, sin u)`` of the argument of latitude ``u`` from inertial position and velocity.

    ``u`` is measured from the ascending node (``z x h``) in the orbit plane; for an equatorial
    orbit, where the node is undefined, from the inertial x axis.
    """
    h = np.cross(r_N, v_N)
    h_norm = float(np.linalg.norm(h))
    if h_norm == 0.0:
        raise TelemetryError("telemetry: r_BN_N and v_BN_N are parallel; no orbit plane")
    h_hat = h / h_norm
    node = np.cross([0.0, 0.0, 1.0], h)
    n_norm = float(np.linalg.norm(node))
    node = node / n_norm if n_norm > 1e-12 * h_norm else np.array([1.0, 0.0, 0.0])
    u = math.atan2(float(h_hat @ np.cross(node, r_N)), float(node @ r_N))
    return np.array([math.cos(u), math.sin(u)])


_DERIVE = {
    "BN": lambda t, s: t._dcm(s).reshape(-1),
    "sigma_BN": lambda t, s: t._sigma(s),
    "omega_BN_B": lambda t, s: s["omega_BN_B"],
    "r_BN_N": lambda t, s: s["r_BN_N"],
    "v_BN_N": lambda t, s: s["v_BN_N"],
    "battery_charge_fraction": lambda t, s: t._charge_fraction(s),
    "wheel_speed_fraction": lambda t, s: t._wheels(s),
    "sun_B": lambda t, s: s["sun_B"],
    "eclipse": lambda t, s: s["eclipse"],
    "orbit_phase": lambda t, s: orbit_phase(s["r_BN_N"], s["v_BN_N"]),
}
