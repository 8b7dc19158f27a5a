"""The ground side of the prefix-coded columns (:mod:`flight_bundle.downlink.prefix`).

A prefix code is read one codeword after the other, so a packet's coded columns are a serial
chain. :func:`decode_bucket` runs the chains of every packet of a bucket side by side: each
step reads one codeword of every packet with array operations (``MAX_LEN``-bit windows looked
up in the code's table), and the mantissas are read afterwards, all at once. The compiled
kernel (:func:`pipeline.downlink_kernel._prefix_bucket`) walks each chain in a loop instead;
a test pins the two to the same integers. The decoder uses the kernel whenever a stream has
coded columns and numba is installed (a ground dependency); this path is the reference and
the fallback.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from flight_bundle.downlink import prefix

_U1 = np.uint64(1)


@dataclass(frozen=True)
class Tables:
    """Decode tables of a stream's coded columns.

    Attributes:
        columns: The coded columns, in column order.
        sym: ``cols x 2**MAX_LEN`` class of each window (zero rows for uncoded columns).
        length: ``cols x 2**MAX_LEN`` codeword length of each window (same).
    """

    columns: np.ndarray
    sym: np.ndarray
    length: np.ndarray

    @property
    def mask(self) -> np.ndarray:
        m = np.zeros(len(self.sym), bool)
        m[self.columns] = True
        return m


def tables(fields: Sequence) -> Tables | None:
    """The decode tables of a stream's fields; None when no field has a code."""
    codes = tuple(f.code for f in fields)
    return _tables(codes) if any(codes) else None


@lru_cache(maxsize=32)
def _tables(codes: tuple[tuple[int, ...], ...]) -> Tables:
    cols = len(codes)
    sym = np.zeros((cols, 1 << prefix.MAX_LEN), np.uint8)
    length = np.zeros((cols, 1 << prefix.MAX_LEN), np.uint8)
    coded = [c for c, code in enumerate(codes) if code]
    for c in coded:
        sym[c], length[c] = prefix.decode_table(codes[c])
    return Tables(np.array(coded, np.int64), sym, length)


def decode_bucket(
    buf: np.ndarray, start: np.ndarray, limit: np.ndarray, t: Tables, m: int
) -> tuple[np.ndarray, np.ndarray]:
    """The coded columns' rest rows of a bucket of packets.

    ``start``: byte offset of each packet's bit stream in ``buf``; ``limit``: the end of its
    body. Returns ``len(t.columns) x G x m`` zigzag values and each stream's end (byte offset
    after its padding; -1 where the stream runs past ``limit``: a damaged body).
    """
    G = len(start)
    k = len(t.columns)
    out = np.zeros((k, G, m), np.uint64)
    pos = start.astype(np.int64) * 8
    last = len(buf) - 1
    cls = np.empty((k, m, G), np.int64)
    at = np.empty((k, m, G), np.int64)
    shift = np.int64(24 - prefix.MAX_LEN)
    mask = (1 << prefix.MAX_LEN) - 1
    for j, c in enumerate(t.columns.tolist()):
        sym, length = t.sym[c], t.length[c]
        for i in range(m):
            b = pos >> 3
            w = (buf.take(np.minimum(b, last)).astype(np.int64) << 16
                 | buf.take(np.minimum(b + 1, last)).astype(np.int64) << 8
                 | buf.take(np.minimum(b + 2, last)).astype(np.int64))
            w = (w >> (shift - (pos & 7))) & mask
            s = sym[w].astype(np.int64)
            pos += length[w]
            cls[j, i] = s
            at[j, i] = pos
            pos += np.maximum(s - 1, 0)
    end = (pos + 7) >> 3
    end = np.where(end > limit, -1, end)
    mb = np.maximum(cls - 1, 0)
    v = _read_bits(buf, at, mb)
    top = np.where(cls > 0, _U1 << np.maximum(cls - 1, 0).astype(np.uint64), np.uint64(0))
    out[:] = (top | v).transpose(0, 2, 1)
    return out, end


def _read_bits(buf: np.ndarray, at: np.ndarray, nbits: np.ndarray) -> np.ndarray:
    """The ``nbits`` (0..63) bits at bit offset ``at`` of ``buf`` (most significant first)."""
    b = at >> 3
    s = (at & 7).astype(np.uint64)
    last = len(buf) - 1
    w = np.zeros(at.shape, np.uint64)
    for j in range(8):
        w |= buf.take(np.minimum(b + j, last)).astype(np.uint64) << np.uint64(56 - 8 * j)
    x = buf.take(np.minimum(b + 8, last)).astype(np.uint64)
    top = (w << s) | (x >> (np.uint64(8) - s))
    n = nbits.astype(np.uint64)
    return np.where(nbits > 0, top >> np.where(nbits > 0, np.uint64(64) - n, np.uint64(0)), np.uint64(0))
