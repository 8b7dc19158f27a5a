"""Prefix codes of the residual columns zstd cannot squeeze.

Attitude, rates, GPS and battery residuals are close to noise at their declared precision:
a code fitted to each column's distribution sends them in fewer bits than byte planes and
zstd do. A column with a code in the layout (:attr:`schemas.packet.FieldSpec.code`)
sends the residuals of its rows ``2..n-1`` (the head rows stay byte planes) as, per value, the
canonical prefix codeword of its *class* (the bit length of the zigzag residual: 0 for 0, else
``floor(log2 u) + 1``) followed by the ``class - 1`` bits below its leading one, most
significant first. The codes are trained on the ground, on a twin rollout of the bundle
(:mod:`pipeline.downlink.prefix_codes`, :mod:`pipeline.downlink.training`), so a flight
computer only looks up a table and packs bits, with array operations (:func:`encode_columns`,
:func:`pack`).

In the column body the coded columns of the rest block have the width code :data:`CODED`;
their bits follow the byte planes,
column after column in column order, each column's values in row order, the whole stream
padded with zero bits to a byte.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from schemas.packet import CODE_CLASSES, CODE_MAX_LEN

#: Classes of a residual: its bit length, 0..64.
CLASSES = CODE_CLASSES
#: Longest codeword [bit]: the ground decodes with tables of ``2**MAX_LEN`` entries.
MAX_LEN = CODE_MAX_LEN

#: Width code of a column whose rest rows are prefix coded.
CODED = 5
_U1 = np.uint64(1)


def classes(u: np.ndarray) -> np.ndarray:
    """Bit length of each unsigned value (0 for 0), exact for all 64 bits."""
    u = np.asarray(u, np.uint64)
    _, e = np.frexp(u.astype(np.float64))  # u in [2**(e-1), 2**e), but for rounding up near 2**e
    e = e.astype(np.int64)
    if not u.size or u.max() < np.uint64(1 << 53):  # exact as a float
        return e
    e = np.minimum(e, 64)
    return e - ((e > 0) & ((u >> np.maximum(e - 1, 0).astype(np.uint64)) == 0))


def canonical(lengths: Sequence[int]) -> np.ndarray:
    """Canonical codewords (uint64) of ``lengths``: shorter first, then by symbol."""
    lens = np.asarray(lengths, np.int64)
    if (lens < 1).any() or (lens > MAX_LEN).any() or float(np.sum(2.0 ** -lens)) > 1.0:
        raise ValueError(f"code lengths {list(lengths)} are not a prefix code of at most {MAX_LEN} bits")
    code = np.zeros(len(lens), np.uint64)
    next_code, prev = 0, 0
    for s in np.lexsort((np.arange(len(lens)), lens)):
        next_code <<= int(lens[s]) - prev
        prev = int(lens[s])
        code[s] = next_code
        next_code += 1
    return code


def pack(values: np.ndarray, nbits: np.ndarray) -> bytes:
    """Concatenate the ``nbits`` (0..64) bits of each value (each below ``2**nbits``), most
    significant first, padded with zero bits to a byte."""
    v = np.asarray(values, np.uint64)
    nbits = np.asarray(nbits, np.int64)
    end = np.cumsum(nbits)
    total = int(end[-1]) if len(end) else 0
    if not total:
        return b""
    start = end - nbits
    word = start >> 6
    over = (start & 63) + nbits - 64  # > 0: the value runs into the next word
    # in its word: shifted up to its place, or (running over) its top bits down to the end
    hi = (v >> np.maximum(over, 0).astype(np.uint64)) << np.maximum(-over, 0).astype(np.uint64)
    out = np.zeros(int(word[-1]) + 2, np.uint64)
    # the values sit in disjoint bits and in word order: OR each word's run of values at once
    first = np.flatnonzero(np.r_[True, word[1:] != word[:-1]])
    out[word[first]] = np.bitwise_or.reduceat(hi, first)
    spill = np.flatnonzero(over > 0)  # at most one value runs into a given word
    if len(spill):
        out[word[spill] + 1] |= v[spill] << (64 - over[spill]).astype(np.uint64)
    return out.astype(">u8").tobytes()[: (total + 7) >> 3]


@dataclass(frozen=True)
class StreamCode:
    """The prefix codes of one stream's coded columns, as the encoder uses them.

    Attributes:
        columns: The coded columns, in column order.
        words: ``len(columns) x CLASSES`` canonical codewords.
        lengths: ``len(columns) x CLASSES`` their lengths [bit].
    """

    columns: np.ndarray
    words: np.ndarray
    lengths: np.ndarray


def stream_codes(fields: Sequence) -> StreamCode | None:
    """The :class:`StreamCode` of a stream's fields (:attr:`schemas.packet.FieldSpec.code`);
    None when none has a code."""
    coded = [c for c, f in enumerate(fields) if f.code]
    if not coded:
        return None
    lengths = np.array([fields[c].code for c in coded], np.int64)
    return StreamCode(np.array(coded, np.int64), np.stack([canonical(lens) for lens in lengths]), lengths)


def encode_columns(u: np.ndarray, code: StreamCode) -> bytes:
    """The bit stream of ``u`` (``rows x k`` unsigned residuals of the coded columns, in
    column order) under ``code``."""
    rows, k = u.shape
    if not rows or not k:
        return b""
    cols = np.ascontiguousarray(u.T)  # column after column, rows in order
    cls = classes(cols)
    at = np.arange(k)[:, None]
    word = code.words[at, cls]  # k x rows
    length = code.lengths[at, cls]
    mbits = np.maximum(cls - 1, 0)
    mant = cols & ((_U1 << mbits.astype(np.uint64)) - _U1)
    nbits = length + mbits
    if int(nbits.max()) <= 64:  # the usual case: codeword and mantissa as one value
        return pack(((word << mbits.astype(np.uint64)) | mant).ravel(), nbits.ravel())
    return pack(np.stack([word, mant], axis=-1).ravel(), np.stack([length, mbits], axis=-1).ravel())
