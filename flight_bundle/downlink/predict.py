"""Column predictors of the packet body, shared by the onboard encoder and the ground decoder.

Every column of a body is sent as the residual of one predictor, chosen per packet as the one
whose residuals cost the fewest bits (``sum log2(1 + |r|)``). Rows 0 and 1 are sent as ``q0``
and ``q1 - q0`` for all three:

- ``OFFSET``: ``q[i] - q[0]``
- ``DELTA``: ``q[i] - q[i-1]``
- ``SINE``: ``q[i] - (rint(c q[i-1]) - q[i-2])``, ``c = k / 2**29`` sent as an int32 per
  column (a sampled sinusoid has ``c = 2 cos(w dt)``: an orbit's position and velocity;
  ``c = 2`` is a straight line)

All predictions are computed from the integer steps only, with the same numpy code on both
ends, so the decoder rebuilds the exact integers the encoder had.
"""

from __future__ import annotations

import numpy as np

OFFSET, DELTA, SINE = range(3)
N_PREDICTORS = 3
LIMIT = 2.0**62  # float predictions are clipped here before the integer cast
SINE_ONE = 2**29  # fixed-point scale of a sinusoid coefficient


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
