"""Re-derive the observation from decoded telemetry, vectorised over a window of records.

The observation tier is a deterministic function of the telemetry tier through the bundle's
translator, so the encoder sends only the residual ``q(observation) - q(derive(telemetry))``
(``q``: quantised to the observation step) and the ground, which has the same translator config
in the layout, adds ``q(derive(telemetry))`` back. Both ends run this module on the *quantised*
telemetry (integer steps times the step, what the ground decodes), so the residual of a
consistent record is 0 and the observation still decodes to within half its step whatever the
translator did: a record the translator treated differently only costs a larger residual.

This mirrors :class:`flight_bundle.translator.Translator` feature by feature (the same formulas,
arrays instead of scalars), without its checks: a row it cannot derive comes out NaN and the
encoder sends that row's observation in full. Unit-free and numpy-only (onboard rule).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from schemas.specs import ObservationSpec
from schemas.telemetry import SIGNALS, TranslatorConfig


class Deriver:
    """``rows x telemetry columns`` (each column's own unit) -> ``rows x observation`` (normalised).

    Args:
        config: The bundle's translator config (columns with SI factors, battery, wheels).
        spec: The observation spec.
        columns: Telemetry column names in the order of the input matrix's columns.
    """

    def __init__(self, config: TranslatorConfig, spec: ObservationSpec, columns: list[str]):
        self.config = config
        self.spec = spec
        by_name = {c.column: c for c in config.columns}
        self._slots: list[tuple[int, str, int, float]] = []  # (input column, signal, index, si)
        self._counts: dict[str, int] = {}
        for j, name in enumerate(columns):
            col = by_name.get(name)
            if col is None:
                continue
            sig, _, rest = col.signal.partition("[")
            self._counts[sig] = SIGNALS[sig][1] or config.n_wheels
            self._slots.append((j, sig, int(rest[:-1]) if rest else 0, col.si_factor))
        self._scales = np.array([c.scale for c in spec.components], dtype=np.float64)
        self._scaled = np.flatnonzero(self._scales != 1.0)  # x / 1.0 is x: skip those rows
        self._si = np.ones(len(columns))
        for j, _, _, si in self._slots:
            self._si[j] = si
        # A signal whose components are consecutive input columns in index order is a view of
        # the SI matrix (no copy); any other gets its own array, NaN where no column feeds it.
        self._views: dict[str, int] = {}
        for name, count in self._counts.items():
            mine = [(j, index) for j, sig, index, _ in self._slots if sig == name]
            j0 = mine[0][0]
            if [index for _, index in mine] == list(range(count)) and [j for j, _ in mine] == list(
                range(j0, j0 + count)
            ):
                self._views[name] = j0
        self._features = []
        for comp in spec.components:
            if not self._features or self._features[-1][0] != comp.feature:
                self._features.append((comp.feature, spec.feature_slice(comp.feature)))
        self._ocv = np.asarray(config.battery_ocv_V, dtype=np.float64)
        self._soc = np.asarray(config.battery_soc, dtype=np.float64)
        self._wmax = np.asarray(config.wheel_max_speed_rad_s, dtype=np.float64)

    def derive(self, tlm: np.ndarray) -> np.ndarray:
        """The normalised observation of every row (NaN where a row cannot be derived).

        ``rows x telemetry columns`` in, ``rows x observation`` out (a transposed view of
        :meth:`derive_columns`, which does the work).
        """
        return self.derive_columns(np.asarray(tlm).T).T

    def derive_columns(self, columns: np.ndarray, overwrite: bool = False) -> np.ndarray:
        """``telemetry columns x rows`` -> ``observation components x rows``.

        Column-major throughout: every signal and feature is a contiguous row of values, so
        each formula is one pass over contiguous memory (the onboard encoder and the ground
        decoder both call this, so they compute the same bits). ``overwrite``: convert
        ``columns`` to SI in place (saves a copy of the telemetry).
        """
        rows = columns.shape[1]
        sig = _Signals(self, columns, overwrite)
        out = np.empty((self.spec.size, rows))
        filled = np.zeros(self.spec.size, bool)
        with np.errstate(all="ignore"):
            for feature, where in self._features:
                fn = _FEATURES.get(feature)
                if fn is None:
                    continue
                try:
                    value = fn(self, sig)
                except KeyError:  # the signals this feature needs are not in the telemetry
                    continue
                if isinstance(value, list):  # rows of a feature, written in place (no stack)
                    for k, row in zip(range(where.start, where.stop), value, strict=True):
                        out[k] = row
                else:
                    out[where] = value
                filled[where] = True
            if not filled.all():
                out[~filled] = np.nan
            for i in self._scaled:  # row by row: in place, no gather of the scaled rows
                out[i] /= self._scales[i]
            return out

    # -- features (see flight_bundle.translator for the scalar versions), each ``k x rows`` --

    def _dcm(self, s: dict[str, np.ndarray]) -> np.ndarray | list[np.ndarray]:
        if "attitude_rpy" in s:
            return dcm_from_rpy_columns(*s["attitude_rpy"])
        return dcm_from_mrp(short_mrp(s["sigma_BN"].T)).reshape(-1, 9).T

    def _sigma(self, s: dict[str, Any]) -> np.ndarray | list[np.ndarray]:
        if "attitude_rpy" in s:
            return mrp_from_rpy_columns(*s["attitude_rpy"])
        return short_mrp(s["sigma_BN"].T).T

    def _charge(self, s: dict[str, np.ndarray]) -> np.ndarray:
        cap = self.config.battery_capacity_J
        if "battery_charge" in s and not ("battery_voltage" in s and "battery_current" in s):
            return s["battery_charge"][0] / cap
        V = s["battery_voltage"][0]
        current = np.abs(s["battery_current"][0])
        direction = s["battery_current_direction"][0]
        ocv = V - np.copysign(1.0, direction) * current * self.config.battery_internal_resistance_ohm
        soc = np.interp(ocv, self._ocv, self._soc)
        return np.where(np.isfinite(ocv), soc, np.nan)


class _Signals(dict):
    """The telemetry's signals in SI (``k x rows`` each) for :meth:`Deriver.derive_columns`,
    each converted when a feature first reads it: a signal no feature reads is never converted,
    and one whose SI factors are all 1 is the input's own rows (``x * 1.0`` is ``x``). A signal
    no column feeds raises KeyError (its feature is skipped). ``overwrite``: convert in place."""

    def __init__(self, deriver: Deriver, columns: np.ndarray, overwrite: bool) -> None:
        super().__init__()
        self._d, self._columns, self._overwrite = deriver, columns, overwrite

    def __contains__(self, name: object) -> bool:
        return dict.__contains__(self, name) or name in self._d._counts

    def __missing__(self, name: str) -> np.ndarray:
        d, cols = self._d, self._columns
        count = d._counts[name]
        if name in d._views:  # consecutive input rows: a view, scaled unless every factor is 1
            a = d._views[name]
            block, factor = cols[a : a + count], d._si[a : a + count, None]
            value = block if (factor == 1.0).all() else np.multiply(
                block, factor, out=block if self._overwrite else None)
        else:  # its own array, NaN where no column feeds it
            value = np.full((count, cols.shape[1]), np.nan)
            for j, sig, index, si in d._slots:
                if sig == name:
                    np.multiply(cols[j], si, out=value[index])
        self[name] = value
        return value


def dcm_from_rpy_columns(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> list[np.ndarray]:
    """The nine entries of [BN] = R1(roll) R2(pitch) R3(yaw), row-major, from angle arrays [rad]."""
    cr, sr = np.cos(roll), np.sin(roll)
    cp, sp = np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    return [cp * cy, cp * sy, -sp,
            sr * sp * cy - cr * sy, sr * sp * sy + cr * cy, sr * cp,
            cr * sp * cy + sr * sy, cr * sp * sy - sr * cy, cr * cp]


def mrp_from_rpy_columns(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> list[np.ndarray]:
    """The three MRPs (``|sigma| <= 1``) of 3-2-1 Euler angle arrays [rad] (see :func:`mrp_from_rpy`)."""
    h = 0.5 * np.stack([roll, pitch, yaw])
    c, s = np.cos(h), np.sin(h)
    cr, cp, cy, sr, sp, sy = c[0], c[1], c[2], s[0], s[1], s[2]
    cpcy, spsy, cpsy, spcy = cp * cy, sp * sy, cp * sy, sp * cy
    b0 = cr * cpcy + sr * spsy
    den = np.where(b0 < 0, -1.0, 1.0) / (1.0 + np.abs(b0))
    return [(sr * cpcy - cr * spsy) * den, (cr * spcy + sr * cpsy) * den,
            (cr * cpsy - sr * spcy) * den]


def dcm_from_rpy(rpy: np.ndarray) -> np.ndarray:
    """``rows x 3 x 3`` [BN] = R1(roll) R2(pitch) R3(yaw) from ``rows x 3`` angles [rad]."""
    return np.stack(dcm_from_rpy_columns(*rpy.T), axis=-1).reshape(-1, 3, 3)


def mrp_from_rpy(rpy: np.ndarray) -> np.ndarray:
    """``rows x 3`` MRPs with ``|sigma| <= 1`` of 3-2-1 Euler angles [rad] (yaw, pitch, roll).

    Through the Euler parameters (Schaub & Junkins eq. 3.93): the same attitude as
    ``mrp_from_dcm(dcm_from_rpy(rpy))`` to rounding, in a fifth of the array passes.
    """
    return np.stack(mrp_from_rpy_columns(*rpy.T), axis=1)


def mrp_from_dcm(BN: np.ndarray) -> np.ndarray:
    """``rows x 3`` MRPs with ``|sigma| <= 1`` of ``rows x 3 x 3`` [BN] (Sheppard's method)."""
    tr = BN[:, 0, 0] + BN[:, 1, 1] + BN[:, 2, 2]
    b2 = np.stack([(1 + tr) / 4, (1 + 2 * BN[:, 0, 0] - tr) / 4,
                   (1 + 2 * BN[:, 1, 1] - tr) / 4, (1 + 2 * BN[:, 2, 2] - tr) / 4], axis=1)
    i = np.argmax(np.nan_to_num(b2, nan=-1.0), axis=1)
    big = np.sqrt(np.take_along_axis(b2, i[:, None], axis=1)[:, 0])
    d12, d20, d01 = BN[:, 1, 2] - BN[:, 2, 1], BN[:, 2, 0] - BN[:, 0, 2], BN[:, 0, 1] - BN[:, 1, 0]
    s01, s20, s12 = BN[:, 0, 1] + BN[:, 1, 0], BN[:, 2, 0] + BN[:, 0, 2], BN[:, 1, 2] + BN[:, 2, 1]
    f = 4 * big
    q = np.empty((len(BN), 4))
    cases = [
        (big, d12 / f, d20 / f, d01 / f),
        (d12 / f, big, s01 / f, s20 / f),
        (d20 / f, s01 / f, big, s12 / f),
        (d01 / f, s20 / f, s12 / f, big),
    ]
    for k, case in enumerate(cases):
        sel = i == k
        for c in range(4):
            q[sel, c] = case[c][sel]
    q = np.where(q[:, :1] < 0, -q, q)
    return q[:, 1:] / (1 + q[:, :1])


def dcm_from_mrp(sigma: np.ndarray) -> np.ndarray:
    """``rows x 3 x 3`` [BN] from ``rows x 3`` MRPs (Schaub & Junkins eq. 3.147)."""
    s = sigma
    s2 = (s * s).sum(axis=1)
    z = np.zeros(len(s))
    S = np.stack([np.stack([z, -s[:, 2], s[:, 1]], -1), np.stack([s[:, 2], z, -s[:, 0]], -1),
                  np.stack([-s[:, 1], s[:, 0], z], -1)], axis=1)
    SS = S @ S
    return np.eye(3) + (8 * SS - 4 * (1 - s2)[:, None, None] * S) / ((1 + s2) ** 2)[:, None, None]


def short_mrp(sigma: np.ndarray) -> np.ndarray:
    s2 = (sigma * sigma).sum(axis=1, keepdims=True)
    return np.where(s2 > 1.0, -sigma / s2, sigma)


def orbit_phase(r: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``rows x 2`` (cos u, sin u) of the argument of latitude (see the translator's)."""
    h = np.cross(r, v)
    hn = np.linalg.norm(h, axis=1)
    h_hat = h / hn[:, None]
    node = np.cross(np.array([0.0, 0.0, 1.0]), h)
    nn = np.linalg.norm(node, axis=1)
    node = np.where((nn > 1e-12 * hn)[:, None], node / nn[:, None], np.array([1.0, 0.0, 0.0]))
    u = np.arctan2((h_hat * np.cross(node, r)).sum(axis=1), (node * r).sum(axis=1))
    out = np.stack([np.cos(u), np.sin(u)], axis=1)
    return np.where((hn > 0)[:, None], out, np.nan)


_FEATURES = {
    "BN": lambda d, s: d._dcm(s),
    "sigma_BN": lambda d, s: d._sigma(s),
    "omega_BN_B": lambda d, s: s["omega_BN_B"],
    "r_BN_N": lambda d, s: s["r_BN_N"],
    "v_BN_N": lambda d, s: s["v_BN_N"],
    "battery_charge_fraction": lambda d, s: d._charge(s),
    "wheel_speed_fraction": lambda d, s: s["wheel_speed"] / d._wmax[:, None],
    "sun_B": lambda d, s: s["sun_B"],
    "eclipse": lambda d, s: s["eclipse"],
    "orbit_phase": lambda d, s: orbit_phase(s["r_BN_N"].T, s["v_BN_N"].T).T,
}
