"""The column body of a decision-tier packet: a window of one tier's records, column-wise.

Column body (before zstd), little-endian: ``u16 n, u16 n_cols, u8 flags`` (bit 0 specials, bit 1
strings); one predictor byte per column (:mod:`flight_bundle.downlink.predict`); one width byte
per column (low nibble: width code of the residuals of rows ``2..n-1``, high nibble: of the two
head rows; codes 0-4 are 0/1/2/4/8 bytes; code 5, rest rows of a column with a prefix code in
the layout: prefix coded, :mod:`flight_bundle.downlink.prefix`); an int32 coefficient per
sinusoid column; the head rows (``q0``, ``q1 - q0``; a time or cycle column's ``q0`` less its
prediction from the packet's headers, :func:`head_bases`), then the residual rows, each as
zigzag integers (small magnitudes have zero high bytes) grouped by width, each group laid out
byte plane, then column, then row (a byte shuffle: zstd sees runs of like bytes); then the
prefix-coded columns' bits (padded to a byte); then the specials (``u16 count``, then ``count``
u16 rows, ``count`` u16 columns, ``count`` u8 codes, then an f64 per code-4 cell: arrays, so the
ground parses them without a loop), then the strings (``u32 length`` + UTF-8 JSON ``[[row,
[text, ...]], ...]``).
"""
from __future__ import annotations

import json
import struct
from collections.abc import Sequence

import numpy as np

import flight_bundle.downlink.predict as predict
import flight_bundle.downlink.prefix as prefix

#: Column body flags: special cells follow, texts follow.
FLAG_SPECIALS, FLAG_STRINGS = 0x01, 0x02

#: Special value codes in a column body.
MISSING, NAN, POS_INF, NEG_INF, RAW = 0, 1, 2, 3, 4
_LIMIT = 2.0**62  # quantised values beyond this are sent raw (code RAW)
#: Column body head: rows, columns, flags (little-endian).
BODY_HEAD = struct.Struct("<HHB")
#: The same fields as a numpy record, to read every body's head at once.
BODY_HEAD_FIELDS = np.dtype([("rows", "<u2"), ("columns", "<u2"), ("flags", "u1")])
#: Sine coefficient of a column (int32, little-endian).
SINE_COEF = np.dtype("<i4")
#: Special cells: their count, then per cell a row, a column and a code; a RAW cell's value.
SPECIALS_COUNT = struct.Struct("<H")
SPECIAL_ROW, SPECIAL_COLUMN, SPECIAL_CODE, SPECIAL_VALUE = (np.dtype(t) for t in ("<u2", "<u2", "u1", "<f8"))
#: Length of the texts' JSON.
STRINGS_LENGTH = struct.Struct("<I")
HEADS = 2  # rows sent with the head width at the start of every column
WIDTHS = (0, 1, 2, 4, 8)  # bytes of each width code
#: Width byte of a column: the rest rows' code in the low nibble, the head rows' in the high.
WIDTH_CODE_BITS = 4
WIDTH_CODE_MASK = (1 << WIDTH_CODE_BITS) - 1
_CODE_OF_WIDTH = np.array([0, 1, 2, 0, 3, 0, 0, 0, 4], dtype=np.int64)  # width (bytes) -> code


def head_bases(fields: Sequence) -> tuple[tuple[int, float], ...]:
    """Columns whose first value is sent against the packet's own headers, as ``(column,
    seconds per step)``: time columns (``time_s``, telemetry carrying the ``time`` signal)
    against the secondary header's time, and the cycle column (``0.0``) against the window's
    first cycle in the tier header. Both ends derive it from the layout."""
    out = []
    for c, f in enumerate(fields):
        if f.key == "cycle":
            out.append((c, 0.0))
        elif f.kind == "float" and (f.key == "time_s" or f.signal == "time"):
            out.append((c, f.step * f.si_factor))
    return tuple(out)


def head_base_matrix(
    bases: Sequence[tuple[int, float]], cols: int, time_s: np.ndarray, first_cycle: np.ndarray
) -> np.ndarray:
    """``packets x cols`` int64 predictions of each packet's first values (zero elsewhere),
    from its header time (:func:`cuc_seconds`) and window first cycle."""
    out = np.zeros((len(time_s), cols), np.int64)
    for c, per_step in bases:
        if per_step == 0.0:
            out[:, c] = first_cycle
            continue
        with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
            x = np.asarray(time_s, np.float64) / per_step
            out[:, c] = np.rint(np.where(np.isfinite(x) & (np.abs(x) < _LIMIT), x, 0.0)).astype(np.int64)
    return out


#: Bit pattern of the NaN that marks a *missing* cell in the encoder's column buffers (a NaN
#: value sent by the bus has the default payload and stays a NaN).
MISS_BITS = 0x7FF8_4D49_5353_0001
MISS = struct.unpack("<d", struct.pack("<Q", MISS_BITS))[0]

#: Special cells of a matrix as four arrays: rows, columns, codes, values (values only matter
#: for code RAW).
Specials = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


def no_specials() -> Specials:
    return (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.uint8), np.zeros(0))


def quantise(
    values: np.ndarray, steps: np.ndarray, present: np.ndarray | None = None
) -> tuple[np.ndarray, Specials]:
    """Float matrix (rows x columns) -> int64 matrix of steps, and the special cells.

    Non-finite, missing (``present`` False, or the :data:`MISS` NaN) and out-of-range cells
    become specials; their integer slot holds the last ordinary value above them in the
    column, so that deltas stay small.
    """
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        scaled = values / steps
        finite = np.isfinite(scaled) & (np.abs(scaled) < _LIMIT)
    if present is not None:
        finite &= present
    if finite.all():
        return np.rint(scaled).astype(np.int64), no_specials()
    ints = np.rint(np.where(finite, scaled, 0.0)).astype(np.int64)
    rows, cols = np.nonzero(~finite)
    v = values[rows, cols]
    missing = v.view(np.uint64) == np.uint64(MISS_BITS)
    if present is not None:
        missing |= ~present[rows, cols]
    codes = np.where(missing, MISSING, np.where(np.isnan(v), NAN, np.where(
        v == np.inf, POS_INF, np.where(v == -np.inf, NEG_INF, RAW)))).astype(np.uint8)
    last = np.where(finite, np.arange(len(ints))[:, None], -1)
    np.maximum.accumulate(last, axis=0, out=last)
    filled = np.take_along_axis(ints, np.maximum(last, 0), axis=0)
    ints = np.where(last >= 0, filled, 0)
    return ints, (rows.astype(np.int64), cols.astype(np.int64), codes, v)


def zigzag(v: np.ndarray) -> np.ndarray:
    """Signed int64 -> unsigned (0, -1, 1, -2 ... -> 0, 1, 2, 3 ...): small magnitudes, small bytes."""
    return ((v << 1) ^ (v >> 63)).view(np.uint64)


def unzigzag(u: np.ndarray) -> np.ndarray:
    u = u.astype(np.uint64, copy=False)
    return (u >> np.uint64(1)).view(np.int64) ^ -(u & np.uint64(1)).view(np.int64)


def _width(peak: int) -> int:
    return 0 if peak == 0 else 1 if peak < 1 << 8 else 2 if peak < 1 << 16 else 4 if peak < 1 << 32 else 8


def _planes(u: np.ndarray, widths: np.ndarray) -> list[bytes]:
    """``rows x cols`` unsigned values, columns of one width together, (plane, column, row)."""
    out = []
    for w in WIDTHS[1:]:
        sel = np.flatnonzero(widths == w)
        if len(sel) and len(u):
            block = np.ascontiguousarray(u[:, sel]).astype(f"<u{w}").view(np.uint8)
            out.append(block.reshape(len(u), len(sel), w).transpose(2, 1, 0).tobytes())
    return out


def _widths(u: np.ndarray, cols: int) -> np.ndarray:
    """Bytes each column needs (0, 1, 2, 4, 8): :func:`_width` of its peak, vectorised."""
    if not len(u):
        return np.zeros(cols, np.int64)
    peaks = u.max(axis=0)
    return ((peaks > 0).astype(np.int64) + (peaks >= np.uint64(1 << 8)) + 2 * (peaks >= np.uint64(1 << 16))
            + 4 * (peaks >= np.uint64(1 << 32)))


#: A body's predictor choice: per column its predictor, the residuals (``rows x cols``) and
#: the sine coefficient of every column.
Choice = tuple[np.ndarray, np.ndarray, np.ndarray]


def residuals(ints: np.ndarray) -> Choice:
    """Choose each column's predictor (:mod:`flight_bundle.downlink.predict`) for ``ints``."""
    q = ints
    n, cols = q.shape
    h = min(HEADS, n)
    coefs = np.full(cols, 2 * predict.SINE_ONE, np.int64)
    with np.errstate(over="ignore", invalid="ignore"):
        kinds = [predict.OFFSET, predict.DELTA] + ([predict.SINE] if n > 3 else [])
        stack = np.empty((len(kinds), n, cols), np.int64)  # the candidates' residuals
        stack[:, :h] = q[:h]
        if h == 2:
            stack[:, 1] -= q[0]
        np.subtract(q[2:], q[0], out=stack[0, 2:])
        np.subtract(q[2:], q[1:-1], out=stack[1, 2:])
        if n > 3:
            coefs = predict.sine_coefficients(q)
            np.subtract(q[2:], predict.sine_predict(q[1:-1], q[:-2], coefs), out=stack[2, 2:])
        cost = np.log2(1.0 + np.abs(stack.astype(np.float64))).sum(axis=1)
        pick = np.argmin(cost, axis=0)
        resid = stack[pick, :, np.arange(cols)].T
        kind = np.asarray(kinds, np.int64)[pick]
    return kind, np.ascontiguousarray(resid), coefs


def residuals_many(mats: Sequence[np.ndarray]) -> list[Choice] | None:
    """:func:`residuals` of several matrices with the same rows in one pass over their columns
    side by side (each column's choice depends on its own values only, so each result is what
    :func:`residuals` gives it alone); None when their row counts differ."""
    if len({len(m) for m in mats}) != 1:
        return None
    offs = np.cumsum([0] + [m.shape[1] for m in mats])
    kind, resid, coefs = residuals(np.hstack(mats))
    return [(kind[a:b], resid[:, a:b], coefs[a:b]) for a, b in zip(offs[:-1], offs[1:], strict=True)]


def sent_residuals(
    ints: np.ndarray, choice: Choice | None = None, base: np.ndarray | None = None,
) -> tuple[Choice, np.ndarray]:
    """The predictor choice of ``ints`` and the zigzag residuals a body sends (``rows x
    cols`` uint64), heads against ``base`` (see :func:`encode_body`)."""
    choice = choice if choice is not None else residuals(ints)
    resid = choice[1]
    if base is not None and len(ints) and base.any():
        resid = resid.copy()
        with np.errstate(over="ignore"):
            resid[0] -= base
    return choice, zigzag(resid)


def encode_body(
    ints: np.ndarray,
    specials: Specials | list | None,
    strings: list[tuple[int, list[str]]],
    choice: Choice | None = None,
    base: np.ndarray | None = None,
    codes: prefix.StreamCode | None = None,
) -> bytes:
    """Column body of ``ints`` (rows x columns of int64), see the module docstring.

    ``choice``: :func:`residuals` of ``ints`` when the caller has it (:func:`residuals_many`).
    ``base``: per column, the prediction of the first value (:func:`head_base_matrix`);
    subtracted from the head of every column.
    ``codes``: the stream's prefix codes (:func:`flight_bundle.downlink.prefix.stream_codes`):
    those columns' rest rows are sent coded.
    """
    if specials is None or (isinstance(specials, list) and not specials):
        specials = no_specials()
    elif isinstance(specials, list):  # (row, col, code, value) tuples
        r_, c_, k_, v_ = zip(*specials, strict=True)
        specials = (np.asarray(r_), np.asarray(c_), np.asarray(k_, np.uint8), np.asarray(v_, float))
    n, cols = ints.shape
    h = min(HEADS, n)
    n_special = len(specials[0])
    (kind, _, coefs), u = sent_residuals(ints, choice, base)
    hw, rw = _widths(u[:h], cols), _widths(u[h:], cols)
    rcode = _CODE_OF_WIDTH[rw]
    bits = b""
    if codes is not None and n > h:
        bits = prefix.encode_columns(u[h:, codes.columns], codes)
        rw = rw.copy()
        rw[codes.columns] = 0
        rcode = rcode.copy()
        rcode[codes.columns] = prefix.CODED
    widths = (rcode | _CODE_OF_WIDTH[hw] << WIDTH_CODE_BITS).astype(np.uint8).tobytes()
    flags = (FLAG_SPECIALS if n_special else 0) | (FLAG_STRINGS if strings else 0)
    parts = [
        BODY_HEAD.pack(n, cols, flags),
        kind.astype(np.uint8).tobytes(),
        widths,
        coefs[kind == predict.SINE].astype(SINE_COEF).tobytes(),
        *_planes(u[:h], hw),
        *_planes(u[h:], rw),
        bits,
    ]
    if n_special:
        srows, scols, scodes, svals = specials
        parts += [
            SPECIALS_COUNT.pack(n_special),
            np.asarray(srows, SPECIAL_ROW).tobytes(),
            np.asarray(scols, SPECIAL_COLUMN).tobytes(),
            np.asarray(scodes, SPECIAL_CODE).tobytes(),
            np.asarray(svals, SPECIAL_VALUE)[np.asarray(scodes) == RAW].tobytes(),
        ]
    if strings:
        text = json.dumps(strings, separators=(",", ":"), ensure_ascii=False).encode()
        parts.append(STRINGS_LENGTH.pack(len(text)) + text)
    return b"".join(parts)
