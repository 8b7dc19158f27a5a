"""Column predictors of the packet body, shared by the onboard encoder and the ground decoder.

Every column of a body is sent as the residual of one predictor, chosen per packet as the one
whose residuals cost the fewest bits (``sum log2(1 + |r|)``). Two families:

*Within a column* (rows 0 and 1 are sent as ``q0`` and ``q1 - q0`` for all four):

- ``OFFSET``: ``q[i] - q[0]``
- ``DELTA``: ``q[i] - q[i-1]``
- ``DELTA2``: ``q[i] - 2 q[i-1] + q[i-2]`` (a straight line through the two previous)
- ``SINE``: ``q[i] - (rint(c q[i-1]) - q[i-2])``, ``c = k / 2**29`` sent as an int32 per
  column (a sampled sinusoid has ``c = 2 cos(w dt)``: an orbit's position and velocity)

*Across columns* (:class:`Relation`, found from the stream's fields by :func:`relations`; every
row, heads included, is ``q - prediction``; the decoder evaluates them after the others):

- ``COMPLEMENT``: the last action probability is one minus the others:
  ``K - sum(q_other)`` with ``K = rint(1 / step)``
- ``ARGMAX``: the action code is ``1 + argmax`` of the probability columns
- ``SUN``: a sun-sensor axis is the body-frame Sun direction ``[BN(roll, pitch, yaw)] s_N``,
  zero in the cylindrical Earth shadow of the GPS position; ``s_N = s0 + ds * row`` is fitted
  per packet and sent as six int32 (``s0 * 2**30``, ``ds * 2**36``); the angles' cosines and
  sines come from the half angles' (:func:`full_trig`), which the observation's MRPs need too

All predictions are computed from the integer steps only, with the same numpy code on both
ends, so the decoder rebuilds the exact integers the encoder had. (A float prediction that
lands within an ulp of a rounding boundary could round differently on a different CPU's libm;
the observation residual in :mod:`flight_bundle.downlink.derive` carries the same caveat.)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

OFFSET, DELTA, DELTA2, SINE, COMPLEMENT, ARGMAX, SUN = range(7)
N_PREDICTORS = 7
WITHIN = (OFFSET, DELTA, DELTA2, SINE)
LIMIT = 2.0**62  # float predictions are clipped here before the integer cast
SINE_ONE = 2**29  # fixed-point scale of a sinusoid coefficient
SUN_S0, SUN_DS = 2.0**30, 2.0**36  # fixed-point scales of the per-packet Sun direction and drift
_I32 = 2**31 - 1
#: [m] Earth's equatorial radius (IERS 2010, as ``schemas.orbit.R_EARTH``, which needs unyt:
#: not onboard) for the cylindrical shadow.
R_EARTH_M = 6378136.6


@dataclass(frozen=True)
class Relation:
    """A column predicted from other columns of the same stream.

    Attributes:
        kind: ``COMPLEMENT``, ``ARGMAX`` or ``SUN``.
        target: The predicted column.
        sources: The columns it is predicted from.
        scales: ``COMPLEMENT``: ``(K,)``; ``SUN``: three [rad/step] of the angles, three
            [m/step] of the position, the sun axis step, the axis (0, 1, 2), then the three
            angles' steps [their unit] and SI factors (:func:`attitude_half_trig`).
    """

    kind: int
    target: int
    sources: tuple[int, ...]
    scales: tuple[float, ...] = ()


def relations(fields: Sequence) -> tuple[Relation, ...]:
    """The cross-column predictors a stream's fields allow (:class:`schemas.packet.FieldSpec`).

    Both ends call this on the same layout, so nothing of it is sent. Sources are never
    targets of a later relation's sources in a way that loops: COMPLEMENT comes before ARGMAX.
    """
    keys = [f.key for f in fields]
    out: list[Relation] = []
    probs = [i for i, k in enumerate(keys) if k.startswith("probs/")]
    if len(probs) >= 2 and len({fields[i].step for i in probs}) == 1:
        k = round(1.0 / fields[probs[0]].step)
        if abs(k * fields[probs[0]].step - 1.0) < 1e-9:
            out.append(Relation(COMPLEMENT, probs[-1], tuple(probs[:-1]), (float(k),)))
    if probs and "action_index" in keys:
        out.append(Relation(ARGMAX, keys.index("action_index"), tuple(probs)))
    sig = {f.signal: i for i, f in enumerate(fields) if getattr(f, "signal", "")}
    att = [sig.get(f"attitude_rpy[{a}]") for a in range(3)]
    pos = [sig.get(f"r_BN_N[{a}]") for a in range(3)]
    if None not in att and None not in pos:
        src = (*att, *pos)
        per = tuple(fields[i].step * getattr(fields[i], "si_factor", 1.0) for i in src)
        att_step = tuple(fields[i].step for i in att)
        att_si = tuple(getattr(fields[i], "si_factor", 1.0) for i in att)
        for a in range(3):
            t = sig.get(f"sun_B[{a}]")
            if t is not None:
                out.append(Relation(SUN, t, src, (*per, fields[t].step, float(a), *att_step, *att_si)))
    return tuple(out)


def sine_coefficients(q: np.ndarray) -> np.ndarray:
    """Per column, the least-squares ``c`` of ``q[i] ~ c q[i-1] - q[i-2]`` as int32 fixed point
    (``c * 2**29``, ``c`` clipped to [-2, 2])."""
    a = q[1:-1].astype(np.float64)
    b = (q[2:] + q[:-2]).astype(np.float64)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        c = _fit(a, b, None)
        if len(a) > 4:  # refit without the rows a jump (an episode reset, a glitch) spoiled
            err = np.abs(b - c * a)
            mid = len(err) // 2  # the (upper) median, by one partition
            keep = err <= 8 * np.partition(err, mid, axis=0)[mid] + 8
            c = _fit(a, b, keep)
    c = np.clip(np.nan_to_num(c, nan=2.0, posinf=2.0, neginf=-2.0), -2.0, 2.0)
    return np.rint(c * SINE_ONE).astype(np.int64)


def _fit(a: np.ndarray, b: np.ndarray, keep: np.ndarray | None) -> np.ndarray:
    """Per column, the least-squares ``c`` of ``b ~ c a`` over the rows ``keep`` (all: None)."""
    if keep is None:
        num, den = (b * a).sum(axis=0), (a * a).sum(axis=0)
    else:
        num, den = np.where(keep, b * a, 0.0).sum(axis=0), np.where(keep, a * a, 0.0).sum(axis=0)
    return np.where(den > 0, num / den, 2.0)


def sine_predict(prev1: np.ndarray, prev2: np.ndarray, coef: np.ndarray) -> np.ndarray:
    """``rint(c q[i-1]) - q[i-2]`` with ``c = coef / 2**29`` (exact in float64).

    Clipped to +-2**62 before the cast: an out-of-range float -> int cast differs between CPUs
    (x86 gives INT64_MIN, ARM saturates), and both ends must predict the same integer.
    """
    guess = np.clip(np.rint(coef / SINE_ONE * prev1.astype(np.float64)), -LIMIT, LIMIT)
    return guess.astype(np.int64) - prev2


def _to_int(x: np.ndarray) -> np.ndarray:
    with np.errstate(invalid="ignore"):
        return np.clip(np.rint(np.nan_to_num(x, nan=0.0)), -LIMIT, LIMIT).astype(np.int64)


def sun_fit(q: np.ndarray, rel: Relation, sun_cols: Sequence[int]) -> np.ndarray | None:
    """Encoder side: the packet's ``s0, ds`` (six int32) from its sunlit rows, None if none."""
    rows = np.arange(len(q))
    sun = q[:, list(sun_cols)].astype(np.float64) * rel.scales[6]
    lit = np.any(sun != 0, axis=1)
    if not lit.any():
        return None
    s_n = _to_inertial(q[lit], rel, sun[lit])
    i = rows[lit].astype(np.float64)
    if lit.sum() >= 2 and np.ptp(i) > 0:
        im = i.mean()
        ds = ((i - im)[:, None] * (s_n - s_n.mean(axis=0))).sum(axis=0) / ((i - im) ** 2).sum()
        s0 = s_n.mean(axis=0) - ds * im
    else:
        ds, s0 = np.zeros(3), s_n.mean(axis=0)
    params = np.concatenate([s0 * SUN_S0, ds * SUN_DS])
    return np.clip(np.rint(np.nan_to_num(params)), -_I32, _I32).astype(np.int64)


def attitude_half_trig(q: np.ndarray, rel: Relation) -> tuple[np.ndarray, np.ndarray]:
    """``3 x rows`` cosines and sines of the half attitude angles, ``0.5 ((q step) si)``.

    The very numbers :func:`flight_bundle.downlink.derive.mrp_from_rpy_columns` computes from
    the same telemetry (the angle as the telemetry's value times its SI factor, halved), so the
    ground computes them once for the Sun predictor and the observation's MRPs.
    """
    return half_trig_of([q[:, rel.sources[a]] for a in range(3)], rel)


def half_trig_of(angles: Sequence[np.ndarray], rel: Relation) -> tuple[np.ndarray, np.ndarray]:
    """:func:`attitude_half_trig` of the three integer angle arrays (any shape, e.g. the ground
    decoder's ``packets x rows``), stacked on a first axis of 3."""
    half = np.stack([0.5 * ((angles[a] * rel.scales[8 + a]) * rel.scales[11 + a]) for a in range(3)])
    return np.cos(half), np.sin(half)


def full_trig(c: np.ndarray, s: np.ndarray) -> tuple[np.ndarray, ...]:
    """cos, sin of roll, pitch, yaw from the half-angle ones: ``c^2 - s^2`` and ``(2 s) c``."""
    out: list[np.ndarray] = []
    for a in range(3):
        out += [c[a] * c[a] - s[a] * s[a], (2.0 * s[a]) * c[a]]
    return tuple(out)


def _to_inertial(q: np.ndarray, rel: Relation, v: np.ndarray) -> np.ndarray:
    """``rows x 3`` [BN]^T v = R3(-yaw) R2(-pitch) R1(-roll) v, from the integer angles."""
    cr, sr, cp, sp, cy, sy = full_trig(*attitude_half_trig(q, rel))
    x, y, z = v[:, 0], v[:, 1], v[:, 2]
    y, z = cr * y - sr * z, sr * y + cr * z  # R1(-roll)
    x, z = cp * x + sp * z, cp * z - sp * x  # R2(-pitch)
    x, y = cy * x - sy * y, sy * x + cy * y  # R3(-yaw)
    return np.stack([x, y, z], axis=1)


def sun_predict(q: np.ndarray, rel: Relation, params: np.ndarray, row: np.ndarray) -> np.ndarray:
    """``rows x 3`` integer predictions of the three sun axes.

    Args:
        q: ``rows x columns`` integers (the sources decoded).
        rel: Any of the stream's SUN relations (they share sources and scales).
        params: ``rows x 6`` int32 ``s0, ds`` of each row's packet.
        row: Each row's index inside its packet.
    """
    rowf = row.astype(np.float64)
    s_n = [params[:, a] / SUN_S0 + params[:, 3 + a] / SUN_DS * rowf for a in range(3)]
    return sun_predict_from(q, rel, s_n)


def sun_direction(params: np.ndarray, n: int) -> list[np.ndarray]:
    """The fitted inertial Sun direction of every row of ``G`` packets of ``n`` rows each.

    ``params``: ``G x 6`` int32 ``s0, ds`` per packet; returns three arrays of ``G * n``
    (packet-major), the same numbers :func:`sun_predict` computes row by row.
    """
    rowf = np.arange(n, dtype=np.float64)
    return [(params[:, a : a + 1] / SUN_S0 + params[:, 3 + a : 4 + a] / SUN_DS * rowf).ravel()
            for a in range(3)]


def sun_predict_from(q: np.ndarray, rel: Relation, s_n: Sequence[np.ndarray]) -> np.ndarray:
    """:func:`sun_predict` given each row's (unnormalised) inertial Sun direction ``s_n``.

    The attitude's cosines and sines are :func:`full_trig` of :func:`attitude_half_trig` (the
    ground's numba kernel computes the same from the same half-angle arrays).
    """
    s0, s1, s2 = s_n
    r0, r1, r2 = (q[:, rel.sources[3 + a]] * rel.scales[3 + a] for a in range(3))
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        norm = np.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
        norm[norm == 0] = 1.0
        s0, s1, s2 = s0 / norm, s1 / norm, s2 / norm
        along = r0 * s0 + r1 * s1 + r2 * s2
        lit = (along > 0.0) | (r0 * r0 + r1 * r1 + r2 * r2 - along * along > R_EARTH_M * R_EARTH_M)
        cr, sr, cp, sp, cy, sy = full_trig(*attitude_half_trig(q, rel))
        # [BN] s with [BN] = R1(roll) R2(pitch) R3(yaw), row by row
        u = cy * s0 + sy * s1  # R3(yaw) s, first two components
        w = cy * s1 - sy * s0
        x = cp * u - sp * s2  # R2(pitch), first and third
        z = sp * u + cp * s2
        body = (x, cr * w + sr * z, cr * z - sr * w)  # R1(roll)
        step = rel.scales[6]
        return np.stack([_to_int(np.where(lit, b / step, 0.0)) for b in body], axis=1)


def relation_predict(
    rel: Relation, q: np.ndarray, params: np.ndarray | None = None,
    row: np.ndarray | None = None, sun: np.ndarray | None = None,
) -> np.ndarray:
    """The integer prediction of ``rel.target`` for every row of ``q``.

    ``sun`` is :func:`sun_predict`'s output when the caller computed it once for all axes.
    """
    if rel.kind == COMPLEMENT:
        return np.int64(int(rel.scales[0])) - q[:, list(rel.sources)].sum(axis=1)
    if rel.kind == ARGMAX:
        return np.argmax(q[:, list(rel.sources)], axis=1).astype(np.int64) + 1
    if sun is None:
        sun = sun_predict(q, rel, params, row)
    return sun[:, int(rel.scales[7])]
