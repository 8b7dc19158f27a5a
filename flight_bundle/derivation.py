"""The observation's arithmetic: SI signals -> the policy's normalised observation.

:class:`Derivation` is written over arrays of records (every signal ``k x rows``): the onboard
cycle runs it on one record (:class:`flight_bundle.translator.Translator`), and the downlink
runs it on a window of quantised telemetry to re-derive the observation it sends as a residual
(:mod:`flight_bundle.downlink.derive`), so both ends compute the same bits from one copy.

* ``sigma_BN`` / ``BN``: the attitude matrix [BN] = R1(roll) R2(pitch) R3(yaw) from the
  estimated 3-2-1 Euler angles, then the MRPs of [BN] (the set with ``|sigma| <= 1``); or from
  reported MRPs or a quaternion (:mod:`flight_bundle.conversions`);
* ``battery_charge_fraction``: from the terminal voltage, corrected for the drop over the
  internal resistance, ``OCV = V - dir * |I| * R``, then the inverse of the OCV curve; or
  from a reported charge (coulomb counting done by the EPS) divided by the capacity;
* ``wheel_speed_fraction``: each wheel's speed over its speed limit;
* ``orbit_phase``: (cos, sin) of the argument of latitude from position and velocity;
* rates, position, velocity, Sun vector and eclipse flag pass through in SI.

Each observation component is then divided by its scale.
"""

from __future__ import annotations

import math
from bisect import bisect_right
from collections.abc import Mapping

import numpy as np

from flight_bundle.conversions import mrp_from_quaternion, mrp_from_quaternion_columns
from schemas.specs import ObservationSpec
from schemas.telemetry import MOUNTED, TranslatorConfig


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


def mrp_from_rpy(roll: float, pitch: float, yaw: float) -> list[float]:
    """One record's :func:`mrp_from_rpy_columns` in scalar arithmetic (the same bits)."""
    cr, cp, cy = math.cos(0.5 * roll), math.cos(0.5 * pitch), math.cos(0.5 * yaw)
    sr, sp, sy = math.sin(0.5 * roll), math.sin(0.5 * pitch), math.sin(0.5 * yaw)
    cpcy, spsy, cpsy, spcy = cp * cy, sp * sy, cp * sy, sp * cy
    b0 = cr * cpcy + sr * spsy
    den = (-1.0 if b0 < 0 else 1.0) / (1.0 + abs(b0))
    return [(sr * cpcy - cr * spsy) * den, (cr * spcy + sr * cpsy) * den,
            (cr * cpsy - sr * spcy) * den]


def short_mrp(s0: float, s1: float, s2: float) -> list[float]:
    """One record's :func:`short_mrp_columns` in scalar arithmetic (the same bits)."""
    q = s0 * s0 + s1 * s1 + s2 * s2
    return [-s0 / q, -s1 / q, -s2 / q] if q > 1.0 else [s0, s1, s2]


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


def orbit_phase(r_N: list[float], v_N: list[float]) -> list[float]:
    """One record's :func:`orbit_phase_columns` in scalar arithmetic (the same bits)."""
    r0, r1, r2 = r_N
    v0, v1, v2 = v_N
    h0, h1, h2 = r1 * v2 - r2 * v1, r2 * v0 - r0 * v2, r0 * v1 - r1 * v0
    h_norm = math.sqrt(h0 * h0 + h1 * h1 + h2 * h2)
    if not h_norm > 0:
        return [math.nan, math.nan]
    n_norm = math.sqrt(h0 * h0 + h1 * h1)
    if n_norm > 1e-12 * h_norm:
        n0, n1 = -h1 / n_norm, h0 / n_norm
    else:
        n0, n1 = 1.0, 0.0
    y = (h0 * n1 * r2 - h1 * n0 * r2 + h2 * (n0 * r1 - n1 * r0)) / h_norm
    u = math.atan2(y, n0 * r0 + n1 * r1)
    return [math.cos(u), math.sin(u)]


def interp(x: float, xp: list[float], fp: list[float]) -> float:
    """``np.interp`` of one finite ``x`` over increasing ``xp``, in scalar arithmetic: numpy's
    own steps (the ends held, a knot's value exact, else ``slope * (x - xp[j]) + fp[j]``)."""
    j = bisect_right(xp, x) - 1
    if j < 0:
        return fp[0]
    if j >= len(xp) - 1:
        return fp[-1]
    if xp[j] == x:
        return fp[j]
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    value = slope * (x - xp[j]) + fp[j]
    if math.isnan(value):  # numpy's fallback for an infinite slope
        value = slope * (x - xp[j + 1]) + fp[j + 1]
        if math.isnan(value) and fp[j] == fp[j + 1]:
            value = fp[j]
    return value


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
        self._ocv_list, self._soc_list = self._ocv.tolist(), self._soc.tolist()
        self._wmax = np.asarray(config.wheel_max_speed_rad_s, dtype=np.float64)
        self._wmax_list = self._wmax.tolist()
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
        if rows is None:  # one checked record: nothing to hide
            out = np.array(self.values(signals))
            out /= self._scales
            return out
        out = np.empty((self.spec.size, rows))
        with np.errstate(all="ignore"):  # NaN and inf of underivable rows are results
            self._fill(out, signals)
            for i in self._scaled:  # row by row: in place, no gather of the scaled rows
                out[i] /= self._scales[i]
        return out

    def _fill(self, out: np.ndarray, signals: Mapping[str, np.ndarray]) -> None:
        for feature, where in self.features:
            try:
                value = FEATURES[feature](self, signals)
            except KeyError:  # the signals this feature needs are not in the telemetry
                out[where] = np.nan
                continue
            if isinstance(value, list):  # rows of a feature, written in place (no stack)
                for k, row in zip(range(where.start, where.stop), value, strict=True):
                    out[k] = row
            else:
                out[where] = value

    def values(self, signals: Mapping[str, np.ndarray]) -> list[float]:
        """One record's observation before scaling, as floats: each feature in scalar
        arithmetic where it has a twin in :data:`ONE_RECORD` (the same operations in the same
        order as its array form, so the same bits), else its array form."""
        values: list[float] = []
        for feature, where in self.features:
            one = ONE_RECORD.get(feature)
            try:
                if one is not None:
                    try:
                        values += one(self, signals)
                        continue
                    except ZeroDivisionError:  # numpy's inf or NaN, from the array form
                        pass
                value = FEATURES[feature](self, signals)
            except KeyError:  # the signals this feature needs are not in the telemetry
                values += [math.nan] * (where.stop - where.start)
                continue
            part = np.empty(where.stop - where.start)
            if isinstance(value, list):
                for k, row in zip(range(len(part)), value, strict=True):
                    part[k] = row
            else:
                part[:] = value
            values += part.tolist()
        if len(values) != self.spec.size:  # a twin of the wrong width: never misaligned
            raise ValueError(f"derivation: {len(values)} values for {self.spec.size} components")
        return values

    def _mounted_one(self, s: Mapping[str, np.ndarray], name: str) -> list[float]:
        value = s[name]
        m = self._mount.get(name)
        return (value if m is None else m @ value).tolist()

    def _sigma_one(self, s: Mapping[str, np.ndarray]) -> list[float]:
        source = self.sources.get("sigma_BN", self.sources.get("BN", ("",)))[0]
        if source == "attitude_rpy":
            return mrp_from_rpy(*s["attitude_rpy"].tolist())
        if source == "quaternion":
            return mrp_from_quaternion(s["quaternion"].tolist(), self._qrows, self._vector_only)
        return short_mrp(*s["sigma_BN"].tolist())

    def _charge_one(self, s: Mapping[str, np.ndarray]) -> list[float]:
        source = self.battery_source
        if source == "battery_soc":
            return [float(s["battery_soc"][0])]
        if source == "battery_charge_remaining":
            energy = float(s["battery_charge_remaining"][0]) * (
                self.config.battery_nominal_voltage_V or math.nan)
            return [energy / self.config.battery_capacity_J]
        if source == "battery_charge":
            return [float(s["battery_charge"][0]) / self.config.battery_capacity_J]
        ocv = self.ocv_one(s)
        return [interp(ocv, self._ocv_list, self._soc_list) if math.isfinite(ocv) else math.nan]

    def ocv_one(self, s: Mapping[str, np.ndarray]) -> float:
        """One record's :meth:`ocv` in scalar arithmetic (the same bits)."""
        V = float(s["battery_voltage"][0])
        current = float(s["battery_current"][0])
        R = self.config.battery_internal_resistance_ohm
        if self._current_sign:
            return V - self._current_sign * current * R
        return V - math.copysign(1.0, float(s["battery_current_direction"][0])) * abs(current) * R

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


#: The signals each feature may be derived from, in order of preference.
FEATURE_OPTIONS: dict[str, list[tuple[str, ...]]] = {
    "BN": [("attitude_rpy",), ("sigma_BN",), ("quaternion",)],
    "sigma_BN": [("attitude_rpy",), ("sigma_BN",), ("quaternion",)],
    "battery_charge_fraction": [("battery_soc",), ("battery_charge_remaining",),
                                ("battery_voltage", "battery_current", "battery_current_direction"),
                                ("battery_charge",)],
    "wheel_speed_fraction": [("wheel_speed",)],
    "orbit_phase": [("r_BN_N", "v_BN_N")],
}


def feature_sources(config: TranslatorConfig) -> dict[str, tuple[str, ...]]:
    """Per derivable feature, the signals it is derived from with this config (the first
    alternative the columns feed; an EPS's own state of charge before the voltage curve)."""
    fed = {c.signal.split("[")[0] for c in config.columns if not c.carried}
    signed = any(c.signal == "battery_current" and c.sign for c in config.columns)
    current = ("battery_voltage", "battery_current") + (() if signed else ("battery_current_direction",))
    options = {**FEATURE_OPTIONS, "battery_charge_fraction": [
        ("battery_soc",), ("battery_charge_remaining",), current, ("battery_charge",)]}
    out = {}
    for feature in FEATURES:
        for option in options.get(feature, [(feature,)]):
            if all(sig in fed for sig in option):
                out[feature] = option
                break
    return out


FEATURES = {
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

#: One record's features in scalar arithmetic (:meth:`Derivation.values`): per feature, the
#: same operations as its entry in :data:`FEATURES`, on floats; a feature not listed takes its
#: array form.
ONE_RECORD = {
    "sigma_BN": lambda d, s: d._sigma_one(s),
    "omega_BN_B": lambda d, s: d._mounted_one(s, "omega_BN_B"),
    "r_BN_N": lambda d, s: s["r_BN_N"].tolist(),
    "v_BN_N": lambda d, s: s["v_BN_N"].tolist(),
    "battery_charge_fraction": lambda d, s: d._charge_one(s),
    "wheel_speed_fraction": lambda d, s: [
        w / m for w, m in zip(d._mounted_one(s, "wheel_speed"), d._wmax_list, strict=True)],
    "sun_B": lambda d, s: d._mounted_one(s, "sun_B"),
    "eclipse": lambda d, s: s["eclipse"].tolist(),
    "orbit_phase": lambda d, s: orbit_phase(s["r_BN_N"].tolist(), s["v_BN_N"].tolist()),
}
