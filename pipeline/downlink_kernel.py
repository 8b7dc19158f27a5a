"""The ground decoder's body kernel compiled with numba: byte planes -> integers in one pass.

:func:`decode_bucket` does for a group of packets with the same row count what the numpy path
in :mod:`pipeline.downlink` (``_planes``, ``unzigzag``, ``_undo_column``) does with whole-array
operations: gather each column's bytes from its width group, undo the zigzag, undo the
column's own predictor (offset, delta, straight line, sinusoid). Cross-column predictors are
left as residuals for the numpy code to add. The numpy path stays the reference and the
fallback when numba is not installed; a test pins the two to the same integers. The sinusoid
step is ``rint(c * q[i-1]) - q[i-2]`` with ``c = k / 2**29`` evaluated in the same order as
:func:`flight_bundle.downlink.predict.sine_predict`, so both give the same integers.

Compiled on first use and cached next to this file (``cache=True``).
"""

from __future__ import annotations

import numpy as np

try:
    import numba
except ImportError:  # pragma: no cover - the numpy path runs without it
    numba = None

_LIMIT = 2.0**62
_SINE_ONE = float(2**29)


def _decode_bucket(buf, heads_off, hw, rw, kind, coef, skip, n, out):  # pragma: no cover - jitted
    G, cols = hw.shape
    h = min(2, n)
    m = n - h
    for g in range(G):
        if skip[g]:
            continue
        pos = heads_off[g]
        for block in range(2):
            rows = h if block == 0 else m
            first = 0 if block == 0 else h
            widths = hw if block == 0 else rw
            for w in (1, 2, 4, 8):
                cnt = 0
                for c in range(cols):
                    if widths[g, c] == w:
                        cnt += 1
                if cnt == 0:
                    continue
                stride = cnt * rows
                rank = 0
                for c in range(cols):
                    if widths[g, c] != w:
                        continue
                    base = pos + rank * rows
                    for i in range(rows):
                        u = np.uint64(0)
                        for b in range(w):
                            u |= np.uint64(buf[base + b * stride + i]) << np.uint64(8 * b)
                        v = np.int64(u >> np.uint64(1)) ^ -np.int64(u & np.uint64(1))
                        out[c, g, first + i] = v
                    rank += 1
                pos += w * stride
            if block == 0:
                for c in range(cols):
                    if widths[g, c] == 0:
                        for i in range(rows):
                            out[c, g, i] = 0
            else:
                for c in range(cols):
                    if widths[g, c] == 0:
                        for i in range(rows):
                            out[c, g, h + i] = 0
        for c in range(cols):
            k = kind[g, c]
            col = out[c, g]
            if k == 0:  # offset from the first value
                q0 = col[0]
                for i in range(1, n):
                    col[i] += q0
            elif k == 1 or (k == 3 and n <= 2):  # delta
                for i in range(1, n):
                    col[i] += col[i - 1]
            elif k == 2:  # straight line: d_i = d_{i-1} + r_i, q_i = q_{i-1} + d_i
                if n > 1:
                    d = col[1]
                    col[1] = col[0] + d
                    for i in range(2, n):
                        d += col[i]
                        col[i] = col[i - 1] + d
            elif k == 3:  # sinusoid
                cf = coef[g, c] / _SINE_ONE
                col[1] += col[0]
                for i in range(2, n):
                    guess = np.rint(cf * float(col[i - 1]))
                    if guess > _LIMIT:
                        guess = _LIMIT
                    elif guess < -_LIMIT:
                        guess = -_LIMIT
                    col[i] += np.int64(guess) - col[i - 2]
            # k >= 4: a cross-column residual, completed by the caller


decode_bucket = (
    numba.njit(cache=True, nogil=True)(_decode_bucket) if numba is not None else None
)
