"""Column bodies -> integers: every intact body of one stream decoded at once, with numpy.

A body (:func:`flight_bundle.downlink.codec.encode_body`) holds per column a predictor and a
width code, the sine coefficients, the zigzag residuals as byte planes grouped by width (or,
for the layout's prefix-coded columns, their bits after the planes), then the special cells and
the texts. Bodies with the same row count are decoded together as ``columns x packets x rows``
arrays; a damaged body is named and left out, never read out of range.
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass
from typing import Any

import numpy as np

from flight_bundle.downlink import codec, predict, prefix, wire
from pipeline.downlink import prefix_codes as downlink_prefix

#: Bytes of each width code (a nibble); codes past the table's widths read as zero bytes.
_WIDTH_OF = np.zeros(1 << codec.WIDTH_CODE_BITS, np.int64)
_WIDTH_OF[: len(codec.WIDTHS)] = codec.WIDTHS


@dataclass
class Bulk:
    """Every intact body of one stream, decoded together: integers and per-packet facts."""

    n: np.ndarray  # packets: rows in each
    ints: np.ndarray  # rows x cols (a view of cols x rows: columns contiguous)
    specials: tuple[np.ndarray, ...]  # packet, row, column, code, value: see _specials
    strings: list[tuple[int, list]]  # (packet, [[row, [text...]], ...])
    k: np.ndarray
    window_first_cycle: np.ndarray
    window_records: np.ndarray


def _planes(take, off: np.ndarray, widths: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
    """``cols x packets x m`` unsigned values of a block of byte planes per packet, and its ends.

    Each packet's block starts at ``off``: columns grouped by width (1, 2, 4, 8 bytes), each
    group laid out byte plane, then column, then row.
    """
    n_packets, cols = widths.shape
    out = np.zeros((cols, n_packets, m), np.uint64)
    pos = off.copy()
    if m == 0:
        return out, pos
    ar = np.arange(m)
    for w in codec.WIDTHS[1:]:
        inw = widths == w
        cnt = inw.sum(axis=1)
        if not cnt.any():
            continue
        gp, cc = np.nonzero(inw)
        rank = (np.cumsum(inw, axis=1) - 1)[gp, cc]
        idx = (pos[gp] + rank * m)[:, None] + ar
        v = take(idx).astype(np.uint64)
        if w > 1:
            stride = (cnt[gp] * m)[:, None]
            for b in range(1, w):
                v |= take(idx + b * stride).astype(np.uint64) << np.uint64(8 * b)
        out[cc, gp] = v
        pos = pos + w * cnt * m
    return out, pos


def _undo_column(resid: np.ndarray, kind: np.ndarray, coef: np.ndarray) -> np.ndarray:
    """``packets x n`` integers of one column from their residuals and each packet's predictor."""
    present = np.unique(kind)
    out = None
    with np.errstate(over="ignore"):
        for k in present:
            if k == predict.DELTA or (k == predict.SINE and resid.shape[1] <= codec.HEADS):
                v = np.cumsum(resid, axis=1)
            elif k == predict.OFFSET:
                v = resid + resid[:, :1]
                v[:, 0] = resid[:, 0]
            elif k == predict.SINE:
                sel = kind == k
                by_row = np.ascontiguousarray(resid[sel].T)  # rows x packets
                y = np.empty_like(by_row)
                y[0] = by_row[0]
                y[1] = by_row[0] + by_row[1]
                c = coef[sel]
                for r in range(2, len(by_row)):
                    y[r] = by_row[r] + predict.sine_predict(y[r - 1], y[r - 2], c)
                v = np.empty_like(resid) if len(present) > 1 else y.T
                if len(present) > 1:
                    v[sel] = y.T
            else:
                v = resid
            if len(present) == 1:
                return np.ascontiguousarray(v)
            out = v.copy() if out is None else out
            out[kind == k] = v[kind == k]
    return out


def _undo(resid: np.ndarray, kind: np.ndarray, coef: np.ndarray) -> np.ndarray:
    """``cols x packets x n`` integers from their residuals and each cell's predictor."""
    values = np.empty_like(resid)
    for c in range(resid.shape[0]):
        values[c] = _undo_column(resid[c], kind[:, c], coef[:, c])
    return values


def parse_bodies(
    bodies: list[bytes], heads: np.ndarray, times: np.ndarray, cols: int,
    bases: tuple[tuple[int, float], ...] = (),
    codes: downlink_prefix.Tables | None = None,
) -> tuple[Bulk | None, list[tuple[int, str]]]:
    """Parse and decode the bodies of one stream, vectorised over its packets.

    ``heads``: each packet's tier header bytes (``packets x TIER_HEADER.size``); ``times``: its
    secondary header's time. Only the body heads are read per packet; packets with the same
    row count are decoded together as ``columns x packets x rows`` arrays (predictor codes,
    widths, byte planes and the predictors undone with array operations), so the cost per
    packet is small whatever its columns' widths and predictors.
    ``bases``: the columns whose first value is sent against the packet's headers
    (:func:`flight_bundle.downlink.codec.head_bases` of the stream's fields). ``codes``: the
    decode tables of its prefix-coded columns (:func:`pipeline.downlink.prefix_codes.tables`); a body
    whose width codes do not code exactly those columns is damaged.
    Returns the decoded bulk and the damaged bodies as ``(index into bodies, reason)``.
    """
    bad: list[tuple[int, str]] = []
    head = codec.BODY_HEAD.size
    if not bodies:
        return None, bad
    lens = np.fromiter(map(len, bodies), np.int64, len(bodies))
    starts = np.concatenate(([0], np.cumsum(lens)[:-1]))
    buf = np.frombuffer(b"".join(bodies), np.uint8)
    # every body's head and every tier header, read as records
    at = np.minimum(starts[:, None] + np.arange(head), max(len(buf) - 1, 0))
    head_bytes = buf[at] if len(buf) else np.zeros((len(bodies), head), np.uint8)
    head_bytes[lens < head] = 0
    body_head = np.ascontiguousarray(head_bytes).view(codec.BODY_HEAD_FIELDS)[:, 0]
    tier = np.ascontiguousarray(np.asarray(heads, np.uint8)).view(wire.TIER_HEADER_FIELDS)[:, 0]
    n = body_head["rows"].astype(np.int64)
    body_flags = body_head["flags"].astype(np.int64)
    ncols = body_head["columns"].astype(np.int64)
    window_first_cycle = tier["window_first_cycle"].astype(np.int64)
    short = lens < head + 2 * cols
    wrong = ~short & ((n < 1) | (ncols != cols))
    if short.any() or wrong.any():
        for j in np.flatnonzero(short):
            bad.append((int(j), f"payload damaged: body of {lens[j]} bytes is shorter than its head"))
        for j in np.flatnonzero(wrong):
            bad.append((int(j), f"payload damaged: bad body header n={n[j]} "
                                f"columns={ncols[j]} (layout has {cols})"))
        return _again(~(short | wrong), bad, bodies, heads, times, cols, bases, codes)
    n_packets = len(bodies)

    def take(idx: np.ndarray) -> np.ndarray:
        return buf.take(idx, mode="clip")  # a damaged body reads garbage, never out of range

    ar = np.arange(cols)
    kind = buf[starts[:, None] + head + ar].astype(np.int64)  # a predictor byte per column
    wcode = buf[starts[:, None] + head + cols + ar].astype(np.int64)  # then a width byte
    rest_code, head_code = wcode & codec.WIDTH_CODE_MASK, wcode >> codec.WIDTH_CODE_BITS
    broken = (kind >= predict.N_PREDICTORS).any(axis=1) | (head_code >= len(codec.WIDTHS)).any(axis=1)
    coded = rest_code == prefix.CODED
    want = (codes.mask if codes is not None else np.zeros(cols, bool))[None, :] & (n > codec.HEADS)[:, None]
    foreign = (rest_code > prefix.CODED).any(axis=1) | (coded != want).any(axis=1)
    bad += [(int(j), "payload damaged: its width codes do not match the layout's prefix-coded columns")
            for j in np.flatnonzero(foreign & ~broken)]
    broken |= foreign
    rw, hw = _WIDTH_OF[rest_code], _WIDTH_OF[head_code]
    nsine = (kind == predict.SINE).sum(axis=1)
    coef_off = starts + head + 2 * cols
    heads_off = coef_off + codec.SINE_COEF.itemsize * nsine
    heads_n = np.minimum(codec.HEADS, n)
    end = heads_off + (hw * heads_n[:, None]).sum(axis=1) + (rw * (n - heads_n)[:, None]).sum(axis=1)
    broken |= end > starts + lens
    coef = np.full((n_packets, cols), 2 * predict.SINE_ONE, np.int64)
    if nsine.any():
        sp, sc = np.nonzero(kind == predict.SINE)
        rank = (np.cumsum(kind == predict.SINE, axis=1) - 1)[sp, sc]
        size = codec.SINE_COEF.itemsize
        raw = take((coef_off[sp] + size * rank)[:, None] + np.arange(size))
        coef[sp, sc] = np.ascontiguousarray(raw).view(codec.SINE_COEF)[:, 0]
    base = codec.head_base_matrix(bases, cols, times, window_first_cycle)
    total = int(n.sum())
    row0 = np.concatenate(([0], np.cumsum(n)[:-1]))
    ints = np.empty((cols, total), np.int64)  # column-major: each column is contiguous
    off = np.zeros(n_packets, np.int64)
    words = None  # the bodies' bits as 64-bit words from every byte, for the prefix-coded columns
    for size in np.unique(n):
        g = np.flatnonzero(n == size)
        h = min(codec.HEADS, int(size))
        head_block = (hw[g] * h).sum(axis=1)
        off[g] = heads_off[g] + head_block + (rw[g] * (int(size) - h)).sum(axis=1)
        pre = codes is not None and size > h  # the coded columns' bits follow the planes
        top, _ = _planes(take, heads_off[g], hw[g], h)
        rest, _ = _planes(take, heads_off[g] + head_block, rw[g], int(size) - h)
        if pre:
            if words is None:
                words = downlink_prefix.windows(buf)
            got, off[g] = downlink_prefix.decode_bucket(words, off[g], starts[g] + lens[g], codes, int(size) - h,
                                                        coded[g])
            sent = coded[g][:, codes.columns].T[:, :, None]  # a damaged body may not have coded them
            rest[codes.columns] = got if sent.all() else np.where(sent, got, rest[codes.columns])
        resid = codec.unzigzag(np.concatenate([top, rest], axis=2) if h < size else top)
        with np.errstate(over="ignore"):
            resid[:, :, 0] += base[g].T
        values = _undo(resid, kind[g], coef[g])
        if len(g) == n_packets:
            ints = values.reshape(cols, total)
        else:
            ints[:, (row0[g][:, None] + np.arange(size)).ravel()] = values.reshape(cols, -1)
    if (off < 0).any():  # a prefix stream ran past its body
        bad += [(int(j), "payload damaged: prefix-coded columns run past the end of the body")
                for j in np.flatnonzero((off < 0) & ~broken)]
        broken |= off < 0
        off = np.maximum(off, 0)
    specials, after = _specials(buf, off, starts + lens, body_flags, n, cols, broken, bad)
    strings: list = []
    for j in np.flatnonzero(((body_flags & codec.FLAG_STRINGS) > 0) & ~broken).tolist():  # the problems' texts
        body, pos = bodies[j], int(after[j] - starts[j])
        try:
            (length,) = codec.STRINGS_LENGTH.unpack_from(body, pos)
            at = pos + codec.STRINGS_LENGTH.size
            strings.append((j, json.loads(body[at : at + length])))
        except (ValueError, struct.error, UnicodeDecodeError) as exc:
            broken[j] = True
            bad.append((j, f"payload damaged: {exc}"))
    if broken.any():
        said = {j for j, _ in bad}
        bad += [(int(j), "payload damaged: body is shorter than its columns need")
                for j in np.flatnonzero(broken) if j not in said]
        return _again(~broken, bad, bodies, heads, times, cols, bases, codes)
    return Bulk(n, ints.T, specials, strings, tier["thin_k"].astype(np.int64), window_first_cycle,
                tier["window_records"].astype(np.int64)), bad


def _specials(
    buf: np.ndarray, off: np.ndarray, ends: np.ndarray, flags: np.ndarray, n: np.ndarray, cols: int,
    broken: np.ndarray, bad: list[tuple[int, str]],
) -> tuple[tuple[np.ndarray, ...], np.ndarray]:
    """The special cells of every packet (body flag 1) as arrays over all of them, and where
    each packet's texts start (past its cells; ``off`` for a packet without them).

    A packet's cells follow its byte planes at ``off``: u16 count, count u16 rows, count u16
    columns, count u8 codes, then an f8 for each ``RAW`` code (:func:`flight_bundle.downlink.codec.encode_body`).
    A packet whose cells run past its body or lie outside it is marked ``broken``, with its
    reason in ``bad``. Returns ``(packet, row, column, code, value)`` arrays (value NaN unless
    ``RAW``).
    """
    after = off.copy()
    has = np.flatnonzero(((flags & codec.FLAG_SPECIALS) > 0) & ~broken)
    if not len(has):
        return (np.zeros(0, np.int64),) * 4 + (np.zeros(0),), after

    def take(idx: np.ndarray) -> np.ndarray:
        return buf.take(idx, mode="clip").astype(np.int64)  # damaged bodies read garbage, in range

    count_size = codec.SPECIALS_COUNT.size
    row_size, col_size = codec.SPECIAL_ROW.itemsize, codec.SPECIAL_COLUMN.itemsize
    cell = row_size + col_size + codec.SPECIAL_CODE.itemsize  # the bytes of one cell's arrays
    value_size = codec.SPECIAL_VALUE.itemsize

    def u16(at: np.ndarray) -> np.ndarray:
        return take(at) | take(at + 1) << 8

    o, end = off[has], ends[has]
    declared = u16(o)
    count = np.where(o + count_size <= end, declared, 0)
    count[o + count_size + cell * count > end] = 0  # runs past the body: broken below
    first = np.repeat(np.cumsum(count) - count, count)
    within = np.arange(int(count.sum())) - first
    pk, m, at = np.repeat(has, count), np.repeat(count, count), np.repeat(o + count_size, count)
    row = u16(at + row_size * within)
    col = u16(at + row_size * m + col_size * within)
    code = take(at + (row_size + col_size) * m + within)
    raw = code == codec.RAW
    per = np.bincount(np.repeat(np.arange(len(has)), count), weights=raw, minlength=len(has)).astype(np.int64)
    rank = np.cumsum(raw) - 1 - np.repeat(np.cumsum(per) - per, count)
    value = np.full(len(code), np.nan)
    where = (at + cell * m + value_size * rank)[raw]
    value[raw] = np.ascontiguousarray(
        buf.take(where[:, None] + np.arange(value_size), mode="clip")).view(codec.SPECIAL_VALUE)[:, 0]
    after[has] = o + count_size + cell * count + value_size * per
    past = (o + count_size > end) | (o + count_size + cell * declared > end) | (after[has] > end)
    outside = np.unique(pk[(row >= n[pk]) | (col >= cols) | (code > codec.RAW)])
    for j in has[past].tolist():
        broken[j] = True
        bad.append((j, "payload damaged: its special cells run past the end of the body"))
    for j in outside.tolist():
        if not broken[j]:
            broken[j] = True
            bad.append((j, "payload damaged: a special cell lies outside the body"))
    return (pk, row, col, code, value), after


def _again(
    good: np.ndarray, bad: list[tuple[int, str]], bodies: list[bytes], heads: np.ndarray, times: np.ndarray,
    *rest: Any,
) -> tuple[Bulk | None, list[tuple[int, str]]]:
    """:func:`parse_bodies` of the ``good`` bodies only; ``bad`` and theirs as indices into all."""
    keep = np.flatnonzero(good)
    bulk, more = parse_bodies([bodies[j] for j in keep.tolist()], heads[keep], times[keep], *rest)
    return bulk, bad + [(int(keep[k]), why) for k, why in more]
