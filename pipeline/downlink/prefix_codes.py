"""The ground side of the prefix-coded columns (:mod:`flight_bundle.downlink.prefix`): their
training (:func:`huffman_lengths`, :func:`train_lengths`) and their decoding.

A prefix code is read one codeword after the other, so a packet's coded columns are a serial
chain. :func:`decode_bucket` runs the chains of every packet of a bucket side by side: each
step reads one codeword of every packet with array operations (a ``MAX_LEN``-bit window, cut
from the 64-bit :func:`windows` of its byte, looked up in the code's table), and the mantissas
are read afterwards, all at once.
"""

from __future__ import annotations

import heapq
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from flight_bundle.downlink import prefix

_U1 = np.uint64(1)


def huffman_lengths(counts: Sequence[float], max_len: int = prefix.MAX_LEN) -> tuple[int, ...]:
    """Codeword lengths of a Huffman code of ``counts`` (every symbol gets a codeword: zero
    counts are treated as half an observation), none longer than ``max_len``."""
    c = np.maximum(np.asarray(counts, np.float64), 0.5)
    if len(c) > 1 << max_len:
        raise ValueError(f"{len(c)} symbols do not fit codewords of at most {max_len} bits")
    floor = 0.0
    while True:
        lengths = _huffman(np.maximum(c, floor))
        if max(lengths) <= max_len:
            return lengths
        floor = max(floor * 2.0, c.sum() / 2.0 ** (max_len - 1))  # flatten the rare symbols


def _huffman(c: np.ndarray) -> tuple[int, ...]:
    if len(c) == 1:
        return (1,)
    heap = [(float(x), i, (i,)) for i, x in enumerate(c)]
    heapq.heapify(heap)
    lengths = [0] * len(c)
    tick = len(c)
    while len(heap) > 1:
        a, _, sa = heapq.heappop(heap)
        b, _, sb = heapq.heappop(heap)
        for i in sa + sb:
            lengths[i] += 1
        heapq.heappush(heap, (a + b, tick, sa + sb))
        tick += 1
    return tuple(lengths)


def train_lengths(counts: np.ndarray, threshold_bits: float) -> tuple[int, ...] | None:
    """The code of a column from its class counts (:func:`flight_bundle.downlink.prefix.classes`
    of its rest rows over a
    training rollout), or None when it would cost no more than ``threshold_bits`` a value: such
    columns are left to zstd, which does better on them (runs, repeats)."""
    counts = np.asarray(counts, np.float64)
    if counts.sum() <= 0:
        return None
    lengths = huffman_lengths(counts)
    bits = float((counts * (np.asarray(lengths) + np.maximum(np.arange(len(counts)) - 1, 0))).sum())
    return lengths if bits / counts.sum() > threshold_bits else None


def decode_table(lengths: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """``(class, codeword length)`` of every ``MAX_LEN``-bit window that starts with a
    codeword of the canonical code of ``lengths`` (uint8 arrays of ``2**MAX_LEN``)."""
    lens = np.asarray(lengths, np.int64)
    code = prefix.canonical(lens)
    sym = np.zeros(1 << prefix.MAX_LEN, np.uint8)
    ln = np.zeros(1 << prefix.MAX_LEN, np.uint8)
    for s in range(len(lens)):
        lo = int(code[s]) << (prefix.MAX_LEN - int(lens[s]))
        hi = lo + (1 << (prefix.MAX_LEN - int(lens[s])))
        sym[lo:hi] = s
        ln[lo:hi] = lens[s]
    return sym, ln


@dataclass(frozen=True)
class Tables:
    """Decode tables of a stream's coded columns.

    Attributes:
        columns: The coded columns, in column order.
        sym: ``cols x 2**MAX_LEN`` class of each window (zero rows for uncoded columns).
        length: ``cols x 2**MAX_LEN`` codeword length of each window (same).
        entry: ``class << 4 | length`` of each window, int64 (the numpy path's one gather).
        run: ``cols x 2**MAX_LEN`` how many class-0 codewords the window starts with, one after
            the other.
        zero: ``cols`` the class-0 codeword's length.
    """

    columns: np.ndarray
    sym: np.ndarray
    length: np.ndarray
    entry: np.ndarray
    run: np.ndarray
    zero: np.ndarray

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
    run = np.zeros((cols, 1 << prefix.MAX_LEN), np.int64)
    zero = np.ones(cols, np.int64)
    w = np.arange(1 << prefix.MAX_LEN)
    for c in coded:
        sym[c], length[c] = decode_table(codes[c])
        zero[c] = codes[c][0]
        word = int(prefix.canonical(codes[c])[0])
        alive = np.ones(len(w), bool)
        for k in range(prefix.MAX_LEN // zero[c]):  # the k-th codeword of the window is class 0's
            shift = prefix.MAX_LEN - (k + 1) * zero[c]
            alive &= ((w >> shift) & ((1 << zero[c]) - 1)) == word
            run[c] += alive
    return Tables(np.array(coded, np.int64), sym, length, sym.astype(np.int64) << 4 | length, run, zero)


def unaligned(buf: np.ndarray) -> np.ndarray:
    """``buf`` as the little-endian uint64 at every byte offset (an unaligned strided view of a
    zero-padded copy, ``len(buf) + 8`` entries)."""
    n = len(buf)
    base = np.zeros((n + 23) // 8 + 1, np.uint64)
    base.view(np.uint8)[:n] = buf
    return np.lib.stride_tricks.as_strided(base, shape=(n + 8,), strides=(1,), writeable=False)


def windows(buf: np.ndarray) -> np.ndarray:
    """The 64 bits from every byte of ``buf`` on (big-endian, zeros past its end), plus one more
    zero word: what :func:`decode_bucket` reads its bits from with one gather each (the
    :func:`unaligned` words, byte-swapped into one array)."""
    return unaligned(buf)[: len(buf) + 1].byteswap()


def decode_bucket(
    words: np.ndarray, start: np.ndarray, limit: np.ndarray, t: Tables, m: int, coded: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The coded columns' rest rows of a bucket of packets.

    ``words``: :func:`windows` of the bodies' buffer; ``start``: byte offset of each packet's bit
    stream in it; ``limit``: the end of its body; ``coded``: ``n_packets x cols``, the columns each packet
    sent coded (None: all of ``t.columns``; the others came as planes: zeros here). Returns
    ``len(t.columns) x n_packets x m`` zigzag values and each stream's end (byte offset after its
    padding; -1 where the stream runs past ``limit``: a damaged body).
    """
    n_packets = len(start)
    k = len(t.columns)
    pos = start.astype(np.int64) * 8
    last = len(words) - 1
    cls = np.empty((k, m, n_packets), np.int64)
    at = np.empty((k, m, n_packets), np.int64)
    shift = np.uint64(64 - prefix.MAX_LEN)
    for j, c in enumerate(t.columns.tolist()):
        entry = t.entry[c]  # class << 4 | codeword length
        g: slice | np.ndarray = slice(None)
        if coded is not None and not coded[:, c].all():  # some packets sent it as planes
            g = np.flatnonzero(coded[:, c])
            cls[j], at[j] = 0, 0
        p = pos[g]
        for i in range(m):
            w = (words.take(np.minimum(p >> 3, last)) << (p & 7).astype(np.uint64)) >> shift
            e = entry.take(w.astype(np.intp))
            s = e >> 4
            p = p + (e & 15)
            cls[j, i, g] = s
            at[j, i, g] = p
            p = p + np.maximum(s - 1, 0)
        pos[g] = p
    end = (pos + 7) >> 3
    end = np.where(end > limit, -1, end)
    v = _read_bits(words, at, np.maximum(cls - 1, 0))
    top = np.where(cls > 0, _U1 << np.maximum(cls - 1, 0).astype(np.uint64), np.uint64(0))
    return (top | v).transpose(0, 2, 1), end


def _read_bits(words: np.ndarray, at: np.ndarray, nbits: np.ndarray) -> np.ndarray:
    """The ``nbits`` (0..63) bits at bit offset ``at`` (most significant first), from the
    :func:`windows` ``words``."""
    b = np.minimum(at >> 3, len(words) - 1)
    s = (at & 7).astype(np.uint64)
    after = words.take(np.minimum(b + 8, len(words) - 1))  # the byte after the window leads it
    top = (words.take(b) << s) | ((after >> np.uint64(1)) >> (np.uint64(63) - s))
    return (top >> np.uint64(1)) >> (np.uint64(63) - nbits.astype(np.uint64))
