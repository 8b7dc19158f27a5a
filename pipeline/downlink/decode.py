"""Ground decoder: downlink packet files -> tidy tables (polars), never crashing on damage.

:func:`decode` reads packet files or directories (one packet per file, or concatenated
streams), checks every packet's CRC (:mod:`pipeline.downlink.packets`), learns the layouts
from the meta packets (or from ``layouts=``), and decodes every intact decision-tier packet
column-wise, vectorised across packets, into one row per decision cycle. Damaged input never
raises: each damaged packet or byte run is listed with its reason (truncated, CRC mismatch,
foreign APID, newer schema, unknown layout, payload damaged), duplicates are decoded once and
counted, sequence gaps are listed per APID, and the thinning each window went through is
listed per tier.

Decoded columns carry their units in their names (``tlm.RW1_SPEED [rpm]``, ``time [s]``,
``obs.battery_charge_fraction [1]``); :func:`write_tables` also writes a sidecar schema JSON.
"""

from __future__ import annotations

import functools
import json
import struct
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import pyarrow as pa
import zstandard
from spacepackets.ccsds.spacepacket import SequenceFlags

from flight_bundle.downlink import predict, prefix, wire
from pipeline.downlink import prefix_codes as downlink_prefix
from pipeline.downlink.packets import (  # noqa: F401 - Packet, split_packets: this module's API too
    Damaged,
    Gap,
    Packet,
    PacketTable,
    iter_inputs,
    read_packets,
    sequence_gaps,
    split_packets,
    unique,
)
from schemas.errors import ConfigError, PacketError, Problem
from schemas.packet import (
    SCHEMA_VERSION,
    FieldSpec,
    PacketConfig,
    PacketLayout,
    StreamLayout,
)

ZSTD_MAGIC = b"\x28\xb5\x2f\xfd"
MAX_BODY = 1 << 24


@dataclass(frozen=True)
class Thinning:
    """One window of one tier that was sent thinned (every k-th record)."""

    apid: int
    tier: int
    window_first_cycle: int
    window_records: int
    k: int
    kept: int

    @property
    def thinned(self) -> int:
        return self.window_records - self.kept


@dataclass
class Decoded:
    """The decoder's output: the tables and everything it noticed on the way."""

    decisions: pl.DataFrame
    events: pl.DataFrame
    layouts: dict[int, PacketLayout]
    columns: list[dict[str, Any]]
    damaged: list[Damaged] = field(default_factory=list)
    gaps: list[Gap] = field(default_factory=list)
    thinning: list[Thinning] = field(default_factory=list)
    duplicates: int = 0
    packets: int = 0
    observation_unrecoverable: int = 0  # residual rows whose telemetry never arrived

    def report(self) -> dict[str, Any]:
        return {
            "packets": self.packets,
            "decision_rows": self.decisions.height,
            "event_rows": self.events.height,
            "duplicates": self.duplicates,
            "observation_unrecoverable": self.observation_unrecoverable,
            "damaged": [asdict(d) for d in self.damaged],
            "gaps": [asdict(g) for g in self.gaps],
            "thinning": [{**asdict(t), "thinned": t.thinned} for t in self.thinning],
        }


# -- meta: layouts --------------------------------------------------------------------------


def _read_meta(table: PacketTable, rows: np.ndarray) -> dict[int, PacketLayout]:
    """Layouts announced in meta packets among ``rows``, by layout id (segments reassembled
    by seq)."""
    found: dict[int, PacketLayout] = {}
    by_apid: dict[tuple[int, int], list[Packet]] = {}
    # a meta packet is a segment, or unsegmented and starts with the zstd magic (a tier's or
    # the events' user data starts with its flags byte): only those can take part
    ud, ue = table.user_data(rows)
    head = table.arr[np.minimum(ud[:, None] + np.arange(4), max(len(table.arr) - 1, 0))] if len(rows) else \
        np.zeros((0, 4), np.uint8)
    magic = (ue - ud >= 4) & (head == np.frombuffer(ZSTD_MAGIC, np.uint8)).all(axis=1)
    for j in rows[(table.flags[rows] != SequenceFlags.UNSEGMENTED) | magic].tolist():
        p = table.packet(j)
        by_apid.setdefault((p.apid, p.layout_id), []).append(p)
    for (apid, layout_id), group in by_apid.items():
        if layout_id in found:
            continue
        starts = [p for p in group if p.user_data[:4] == ZSTD_MAGIC and p.seq_flags in (
            SequenceFlags.FIRST_SEGMENT, SequenceFlags.UNSEGMENTED)]
        by_seq = {p.seq: p for p in group}
        for first in starts:
            chunks, seq, p = [first.user_data], first.seq, first
            while p.seq_flags not in (SequenceFlags.LAST_SEGMENT, SequenceFlags.UNSEGMENTED):
                seq = (seq + 1) % wire.SEQ_MODULO
                p = by_seq.get(seq)
                if p is None or p.seq_flags not in (
                    SequenceFlags.CONTINUATION_SEGMENT, SequenceFlags.LAST_SEGMENT):
                    break
                chunks.append(p.user_data)
            else:
                parsed = _parse_meta(b"".join(chunks), apid, layout_id)
                if parsed is not None:
                    found[layout_id] = parsed
                    break
    return found


def _parse_meta(data: bytes, apid: int, layout_id: int) -> PacketLayout | None:
    """The layout a meta segment announces (``u32`` length, then its JSON), None if it is none."""
    try:
        blob = zstandard.ZstdDecompressor().decompress(data, max_output_size=MAX_BODY)
        (n,) = struct.unpack_from(">I", blob)
        if len(blob) != 4 + n:
            return None
        layout = _layout_from_json(blob[4:])
    except Exception:  # noqa: BLE001 - any failure means "not a meta packet"
        return None
    if layout.layout_id != layout_id or layout.meta_apid != apid:
        return None
    return layout


@functools.lru_cache(maxsize=32)
def _layout_from_json(text: bytes) -> PacketLayout:
    """A layout from its meta packets' JSON, parsed once per text (layouts are frozen): every
    outbox of a bundle announces the same one, and validating it costs ~1 ms."""
    return PacketLayout.model_validate_json(text)


def packet_config_for(mission: Any) -> PacketConfig:
    """The mission's resolved downlink settings (what the bundle ships), checked by laying out.

    Raises:
        ConfigError: a precision, tier or column in ``downlink:`` does not fit the mission.
    """
    from schemas.packet import build_layout

    columns = {k: (v.quantity, v.unit) for k, v in mission.telemetry.columns.items()}
    config = mission.downlink.packet_config(columns)
    try:
        build_layout(config, mission.observation_spec, mission.action_spec,
                     mission.translator_config, mission.name)
    except ValueError as exc:
        raise ConfigError([Problem("mission", "downlink", str(exc))]) from exc
    return config


def load_layout(path: Path) -> PacketLayout:
    """A layout JSON file (``pipeline downlink decode --layout``).

    Raises:
        PacketError: the file is missing or not a packet layout.
    """
    path = Path(path)
    try:
        layout = PacketLayout.model_validate_json(path.read_bytes())
    except (OSError, ValueError) as exc:
        raise PacketError(f"{path}: not a downlink packet layout ({exc})") from exc
    return layout


# -- column decoding ------------------------------------------------------------------------


_WIDTH_OF = np.array([0, 1, 2, 4, 8, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0], dtype=np.int64)


@dataclass
class _Bulk:
    """Every intact body of one stream, decoded together: integers and per-packet facts."""

    n: np.ndarray  # packets: rows in each
    ints: np.ndarray  # rows x cols (a view of cols x rows: columns contiguous)
    specials: tuple[np.ndarray, ...]  # packet, row, column, code, value: see _specials
    strings: list[tuple[int, list]]  # (packet, [[row, [text...]], ...])
    k: np.ndarray
    window_first_cycle: np.ndarray
    window_records: np.ndarray


def _planes(take, off: np.ndarray, widths: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
    """``cols x G x m`` unsigned values of a block of byte planes per packet, and its ends.

    Each packet's block starts at ``off``: columns grouped by width (1, 2, 4, 8 bytes), each
    group laid out byte plane, then column, then row.
    """
    G, cols = widths.shape
    out = np.zeros((cols, G, m), np.uint64)
    pos = off.copy()
    if m == 0:
        return out, pos
    ar = np.arange(m)
    for w in wire.WIDTHS[1:]:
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


def _undo_column(F: np.ndarray, kind: np.ndarray, coef: np.ndarray) -> np.ndarray:
    """``G x n`` integers of one column from their residuals and each packet's predictor
    (cross-column predictors are left as residuals: :func:`_undo` adds their predictions)."""
    present = np.unique(kind)
    out = None
    with np.errstate(over="ignore"):
        for k in present:
            if k == predict.DELTA or (k == predict.SINE and F.shape[1] <= 2):
                v = np.cumsum(F, axis=1)
            elif k == predict.OFFSET:
                v = F + F[:, :1]
                v[:, 0] = F[:, 0]
            elif k == predict.SINE:
                sel = kind == k
                X = np.ascontiguousarray(F[sel].T)  # rows x packets
                y = np.empty_like(X)
                y[0] = X[0]
                y[1] = X[0] + X[1]
                c = coef[sel]
                for r in range(2, len(X)):
                    y[r] = X[r] + predict.sine_predict(y[r - 1], y[r - 2], c)
                v = np.empty_like(F) if len(present) > 1 else y.T
                if len(present) > 1:
                    v[sel] = y.T
            else:
                v = F
            if len(present) == 1:
                return np.ascontiguousarray(v)
            out = v.copy() if out is None else out
            out[kind == k] = v[kind == k]
    return out


def _undo(F: np.ndarray, kind: np.ndarray, coef: np.ndarray) -> np.ndarray:
    """``cols x G x n`` integers from their residuals ``F`` and each cell's predictor."""
    V = np.empty_like(F)
    for c in range(F.shape[0]):
        V[c] = _undo_column(F[c], kind[:, c], coef[:, c])
    return V


def _parse_bodies(
    bodies: list[bytes], heads: np.ndarray, times: np.ndarray, cols: int,
    bases: tuple[tuple[int, float], ...] = (),
    codes: downlink_prefix.Tables | None = None,
) -> tuple[_Bulk | None, list[tuple[int, str]]]:
    """Parse and decode the bodies of one stream, vectorised over its packets.

    ``heads``: each packet's tier header bytes (``packets x TIER_HEADER.size``); ``times``: its
    secondary header's time. Only the body heads are read per packet; packets with the same
    row count are decoded together as ``columns x packets x rows`` arrays (predictor codes,
    widths, byte planes and the predictors undone with array operations), so the cost per
    packet is small whatever its columns' widths and predictors.
    ``bases``: the columns whose first value is sent against the packet's headers
    (:func:`flight_bundle.downlink.wire.head_bases` of the stream's fields). ``codes``: the
    decode tables of its prefix-coded columns (:func:`pipeline.downlink.prefix_codes.tables`); a body
    whose width codes do not code exactly those columns is damaged.
    Returns the decoded bulk and the damaged bodies as ``(index into bodies, reason)``.
    """
    bad: list[tuple[int, str]] = []
    head = wire._BODY_HEAD.size
    if not bodies:
        return None, bad
    lens = np.fromiter(map(len, bodies), np.int64, len(bodies))
    starts = np.concatenate(([0], np.cumsum(lens)[:-1]))
    buf = np.frombuffer(b"".join(bodies), np.uint8)
    # body heads (u16 n, u16 columns, u8 flags, little-endian) and tier headers (u8 flags,
    # u16 k, u32 window first cycle, u16 window records, big-endian), read as arrays
    at = np.minimum(starts[:, None] + np.arange(head), max(len(buf) - 1, 0))
    hb = buf[at].astype(np.int64) if len(buf) else np.zeros((len(bodies), head), np.int64)
    hb[lens < head] = 0
    th = heads
    meta = np.stack([hb[:, 0] | hb[:, 1] << 8, hb[:, 4], th[:, 0], th[:, 1] << 8 | th[:, 2],
                     th[:, 3] << 24 | th[:, 4] << 16 | th[:, 5] << 8 | th[:, 6],
                     th[:, 7] << 8 | th[:, 8]], axis=1)  # n, bflags, flags, k, wfc, wn
    ncols = hb[:, 2] | hb[:, 3] << 8
    short = lens < head + 2 * cols
    wrong = ~short & ((meta[:, 0] < 1) | (ncols != cols))
    if short.any() or wrong.any():
        for j in np.flatnonzero(short):
            bad.append((int(j), f"payload damaged: body of {lens[j]} bytes is shorter than its head"))
        for j in np.flatnonzero(wrong):
            bad.append((int(j), f"payload damaged: bad body header n={meta[j, 0]} "
                                f"columns={ncols[j]} (layout has {cols})"))
        return _again(~(short | wrong), bad, bodies, heads, times, cols, bases, codes)
    P = len(bodies)
    n = meta[:, 0]

    def take(idx: np.ndarray) -> np.ndarray:
        return buf.take(idx, mode="clip")  # a damaged body reads garbage, never out of range

    ar = np.arange(cols)
    kind = buf[starts[:, None] + head + ar].astype(np.int64)
    wcode = buf[starts[:, None] + head + cols + ar].astype(np.int64)
    broken = (kind >= predict.N_PREDICTORS).any(axis=1) | ((wcode >> 4) > 4).any(axis=1)
    coded = (wcode & 15) == prefix.CODED
    want = (codes.mask if codes is not None else np.zeros(cols, bool))[None, :] & (n > wire.HEADS)[:, None]
    foreign = ((wcode & 15) > prefix.CODED).any(axis=1) | (coded != want).any(axis=1)
    bad += [(int(j), "payload damaged: its width codes do not match the layout's prefix-coded columns")
            for j in np.flatnonzero(foreign & ~broken)]
    broken |= foreign
    rw, hw = _WIDTH_OF[wcode & 15], _WIDTH_OF[wcode >> 4]
    nsine = (kind == predict.SINE).sum(axis=1)
    coef_off = starts + head + 2 * cols
    heads_off = coef_off + 4 * nsine
    heads_n = np.minimum(wire.HEADS, n)
    end = heads_off + (hw * heads_n[:, None]).sum(axis=1) + (rw * (n - heads_n)[:, None]).sum(axis=1)
    broken |= end > starts + lens
    coef = np.full((P, cols), 2 * predict.SINE_ONE, np.int64)
    if nsine.any():
        sp, sc = np.nonzero(kind == predict.SINE)
        rank = (np.cumsum(kind == predict.SINE, axis=1) - 1)[sp, sc]
        raw = take((coef_off[sp] + 4 * rank)[:, None] + np.arange(4))
        coef[sp, sc] = np.ascontiguousarray(raw).view("<i4")[:, 0]
    base = wire.head_base_matrix(bases, cols, times, meta[:, 4])
    total = int(n.sum())
    row0 = np.concatenate(([0], np.cumsum(n)[:-1]))
    ints = np.empty((cols, total), np.int64)  # column-major: each column is contiguous
    off = np.zeros(P, np.int64)
    W = None  # the bodies' bits as 64-bit words from every byte, for the prefix-coded columns
    for size in np.unique(n):
        g = np.flatnonzero(n == size)
        h = min(wire.HEADS, int(size))
        hb = (hw[g] * h).sum(axis=1)
        off[g] = heads_off[g] + hb + (rw[g] * (int(size) - h)).sum(axis=1)
        pre = codes is not None and size > h  # the coded columns' bits follow the planes
        top, _ = _planes(take, heads_off[g], hw[g], h)
        rest, _ = _planes(take, heads_off[g] + hb, rw[g], int(size) - h)
        if pre:
            if W is None:
                W = downlink_prefix.windows(buf)
            got, off[g] = downlink_prefix.decode_bucket(W, off[g], starts[g] + lens[g], codes, int(size) - h,
                                                        coded[g])
            sent = coded[g][:, codes.columns].T[:, :, None]  # the rest came as planes
            rest[codes.columns] = got if sent.all() else np.where(sent, got, rest[codes.columns])
        F = wire.unzigzag(np.concatenate([top, rest], axis=2) if h < size else top)
        with np.errstate(over="ignore"):
            F[:, :, 0] += base[g].T
        V = _undo(F, kind[g], coef[g])
        if len(g) == P:
            ints = V.reshape(cols, total)
        else:
            ints[:, (row0[g][:, None] + np.arange(size)).ravel()] = V.reshape(cols, -1)
    if (off < 0).any():  # a prefix stream ran past its body
        bad += [(int(j), "payload damaged: prefix-coded columns run past the end of the body")
                for j in np.flatnonzero((off < 0) & ~broken)]
        broken |= off < 0
        off = np.maximum(off, 0)
    specials, after = _specials(buf, off, starts + lens, meta[:, 1], n, cols, broken, bad)
    strings: list = []
    for j in np.flatnonzero(((meta[:, 1] & 2) > 0) & ~broken).tolist():  # the problems' texts
        body, pos = bodies[j], int(after[j] - starts[j])
        try:
            (length,) = struct.unpack_from("<I", body, pos)
            strings.append((j, json.loads(body[pos + 4 : pos + 4 + length])))
        except (ValueError, struct.error, UnicodeDecodeError) as exc:
            broken[j] = True
            bad.append((j, f"payload damaged: {exc}"))
    if broken.any():
        said = {j for j, _ in bad}
        bad += [(int(j), "payload damaged: body is shorter than its columns need")
                for j in np.flatnonzero(broken) if j not in said]
        return _again(~broken, bad, bodies, heads, times, cols, bases, codes)
    return _Bulk(n, ints.T, specials, strings, meta[:, 3], meta[:, 4], meta[:, 5]), bad


def _specials(
    buf: np.ndarray, off: np.ndarray, ends: np.ndarray, flags: np.ndarray, n: np.ndarray, cols: int,
    broken: np.ndarray, bad: list[tuple[int, str]],
) -> tuple[tuple[np.ndarray, ...], np.ndarray]:
    """The special cells of every packet (body flag 1) as arrays over all of them, and where
    each packet's texts start (past its cells; ``off`` for a packet without them).

    A packet's cells follow its byte planes at ``off``: u16 count, count u16 rows, count u16
    columns, count u8 codes, then an f8 for each ``RAW`` code (:func:`flight_bundle.downlink.wire.encode_body`).
    A packet whose cells run past its body or lie outside it is marked ``broken``, with its
    reason in ``bad``. Returns ``(packet, row, column, code, value)`` arrays (value NaN unless
    ``RAW``).
    """
    after = off.copy()
    has = np.flatnonzero(((flags & 1) > 0) & ~broken)
    if not len(has):
        return (np.zeros(0, np.int64),) * 4 + (np.zeros(0),), after

    def take(idx: np.ndarray) -> np.ndarray:
        return buf.take(idx, mode="clip").astype(np.int64)  # damaged bodies read garbage, in range

    o, end = off[has], ends[has]
    count = np.where(o + 2 <= end, take(o) | take(o + 1) << 8, 0)
    count[o + 2 + 5 * count > end] = 0  # runs past the body: broken below
    first = np.repeat(np.cumsum(count) - count, count)
    within = np.arange(int(count.sum())) - first
    pk, m, at = np.repeat(has, count), np.repeat(count, count), np.repeat(o + 2, count)
    row = take(at + 2 * within) | take(at + 2 * within + 1) << 8
    col = take(at + 2 * (m + within)) | take(at + 2 * (m + within) + 1) << 8
    code = take(at + 4 * m + within)
    raw = code == wire.RAW
    per = np.bincount(np.repeat(np.arange(len(has)), count), weights=raw, minlength=len(has)).astype(np.int64)
    rank = np.cumsum(raw) - 1 - np.repeat(np.cumsum(per) - per, count)
    value = np.full(len(code), np.nan)
    where = (at + 5 * m + 8 * rank)[raw]
    value[raw] = np.ascontiguousarray(buf.take(where[:, None] + np.arange(8), mode="clip")).view("<f8")[:, 0]
    after[has] = o + 2 + 5 * count + 8 * per
    past = (o + 2 > end) | (o + 2 + 5 * (take(o) | take(o + 1) << 8) > end) | (after[has] > end)
    outside = np.unique(pk[(row >= n[pk]) | (col >= cols) | (code > wire.RAW)])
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
) -> tuple[_Bulk | None, list[tuple[int, str]]]:
    """:func:`_parse_bodies` of the ``good`` bodies only; ``bad`` and theirs as indices into all."""
    keep = np.flatnonzero(good)
    bulk, more = _parse_bodies([bodies[j] for j in keep.tolist()], heads[keep], times[keep], *rest)
    return bulk, bad + [(int(keep[k]), why) for k, why in more]


def _column(
    spec: FieldSpec, ints: np.ndarray, null: np.ndarray, special: tuple, inplace: bool = False,
) -> pl.Series:
    """One decoded column; ``inplace``: a float column's values are written over ``ints``."""
    name = column_name(spec)
    if spec.kind == "enum":  # code -> text by one gather; a bad or missing code gathers None
        k = len(spec.choices)
        ok = (ints >= 0) & (ints < k) & ~null
        lut = pl.Series(name, [*spec.choices, None], dtype=pl.String)
        return lut.gather(pl.Series(np.where(ok, ints, k).astype(np.uint32)))
    if spec.kind == "int":
        return _with_nulls(name, ints, null)
    if inplace:  # the float values overwrite the integers they come from (no new column)
        values = ints.view(np.float64)
        np.multiply(ints, spec.step, out=values)  # numpy copies the overlapping input
    else:
        values = ints * spec.step
    rows, vals = special
    if len(rows):
        values[rows] = vals
    return _with_nulls(name, values, null)


def _with_nulls(name: str, values: np.ndarray, null: np.ndarray) -> pl.Series:
    """A numeric column over ``values``' own memory (no copy), null where ``null``: an Arrow
    array with a validity bitmap (scattering nulls into a polars column copies it)."""
    if not null.any():
        return pl.Series(name, values)
    values = np.ascontiguousarray(values)
    valid = pa.py_buffer(np.packbits(~null, bitorder="little"))
    arrow = pa.Array.from_buffers(pa.from_numpy_dtype(values.dtype), len(values),
                                  [valid, pa.py_buffer(values)])
    return pl.from_arrow(arrow).alias(name)


def column_name(spec: FieldSpec) -> str:
    """Column name with its unit: ``tlm.RW1_SPEED [rpm]``, ``time [s]``; keys stay bare."""
    if spec.name == "time_s":
        return "time [s]"
    if spec.kind in ("enum", "int"):
        return spec.name
    return f"{spec.name} [{spec.unit}]"


@dataclass
class _Rows:
    """One stream's decoded rows (numpy), deduplicated on ``cycle``."""

    stream: StreamLayout
    ints: np.ndarray
    null: np.ndarray
    special: list[tuple[np.ndarray, np.ndarray]]  # per column: rows, values (NaN, inf, raw)
    problems: dict[int, list[str]]
    ks: np.ndarray
    cycles: np.ndarray


_SPECIAL_VALUE = np.array([np.nan, np.nan, np.inf, -np.inf, np.nan])


def _stream_rows(stream: StreamLayout, bulk: _Bulk) -> _Rows:
    cols = len(stream.fields)
    ints = bulk.ints
    pk = np.repeat(np.arange(len(bulk.n)), bulk.n)
    starts = np.concatenate(([0], np.cumsum(bulk.n)[:-1]))
    null = np.zeros(ints.shape, bool, order="F")  # like ints: each column contiguous
    j, r, c, code, v = bulk.specials
    row = starts[j] + r
    miss = code == wire.MISSING
    null[row[miss], c[miss]] = True
    rows_s, cols_s, code = row[~miss], c[~miss], code[~miss]
    vals_s = np.where(code == wire.RAW, v[~miss], _SPECIAL_VALUE[code])
    problems: dict[int, list[str]] = {}
    for j, items in bulk.strings:
        for item in items:
            if isinstance(item, list) and len(item) == 2 and isinstance(item[0], int):
                r, texts = item
                if 0 <= r < bulk.n[j] and isinstance(texts, list):
                    problems[int(starts[j]) + r] = [str(t) for t in texts]
    cycles = ints[:, 0]
    keep = np.arange(len(cycles))
    if len(cycles) > 1 and not (cycles[1:] > cycles[:-1]).all():
        _, first = np.unique(cycles, return_index=True)
        keep = np.sort(first)
    if len(keep) < len(cycles):  # duplicates of a cycle (a re-sent window): keep the first
        remap = np.full(len(cycles), -1)
        remap[keep] = np.arange(len(keep))
        ints, null, pk = ints[keep], null[keep], pk[keep]
        live = remap[rows_s] >= 0
        rows_s, cols_s, vals_s = remap[rows_s[live]], cols_s[live], vals_s[live]
        problems = {int(remap[r]): t for r, t in problems.items() if remap[r] >= 0}
        cycles = cycles[keep]
    special = [(rows_s[cols_s == c], vals_s[cols_s == c]) for c in range(cols)]
    return _Rows(stream, ints, null, special, problems, bulk.k[pk], cycles)


def _restore_observation(layout: PacketLayout, rows: list[_Rows]) -> int:
    """Add the re-derived observation back to residual rows; returns rows left unrecoverable.

    A row sent as a residual (``obs.basis`` 1) whose telemetry did not arrive cannot be
    restored: its observation becomes null, and the count is reported.
    """
    from flight_bundle.downlink.derive import Deriver

    targets = [r for r in rows if any(f.residual for f in r.stream.fields)]
    if not targets or layout.translator is None or layout.observation is None:
        return 0
    names, tlm_parts = [], []
    for r in rows:
        cols = [i for i, f in enumerate(r.stream.fields) if f.key.startswith("telemetry/")]
        if cols:
            names += [r.stream.fields[i].key.partition("/")[2] for i in cols]
            tlm_parts.append((r, np.array(cols)))
    deriver = Deriver(layout.translator, layout.observation, names)
    index = {n: i for i, n in enumerate(layout.observation.names)}
    lost = 0
    for t in targets:  # column-major throughout: each telemetry column is one contiguous row
        tlm = np.empty((len(names), len(t.cycles)))
        j = 0
        for r, cols in tlm_parts:
            steps = np.array([r.stream.fields[c].step for c in cols])
            same = np.array_equal(r.cycles, t.cycles)
            block = r.ints.T[_span(cols)]
            vals = tlm[j : j + len(cols)] if same else np.empty((len(cols), len(r.cycles)))
            np.multiply(block, steps[:, None], out=vals)
            null = r.null.T[_span(cols)]
            bad = [k for k, c in enumerate(cols) if len(r.special[c][0])]
            if bad or null.any():
                vals[null] = np.nan
                for k in bad:
                    vals[k, r.special[cols[k]][0]] = np.nan
            if not same:  # line the rows up on cycle
                order = np.argsort(r.cycles, kind="stable")
                dst = tlm[j : j + len(cols)]
                if len(order):
                    pos = np.clip(np.searchsorted(r.cycles[order], t.cycles), 0, len(order) - 1)
                    found = r.cycles[order[pos]] == t.cycles
                    dst[:] = vals[:, order[pos]]
                    dst[:, ~found] = np.nan
                else:
                    dst[:] = np.nan
            j += len(cols)
        derived = deriver.derive_columns(tlm, overwrite=True)
        rc = np.array([i for i, f in enumerate(t.stream.fields) if f.residual])
        bc = [i for i, f in enumerate(t.stream.fields) if f.key == "basis"][0]
        comps = [index[t.stream.fields[c].key.partition("/")[2]] for c in rc]
        steps = np.array([t.stream.fields[c].step for c in rc])
        basis = (t.ints[:, bc] == 1) & ~t.null[:, bc]
        T, rs = t.ints.T, _span(rc)
        with np.errstate(invalid="ignore", over="ignore"):
            scaled = derived[_span(comps)] / steps[:, None]
            good = np.abs(scaled) < 2.0**60  # False for NaN too
        if good.all() and basis.all():  # every row a residual, every derivation finite
            T[rs] += np.rint(scaled, out=scaled).astype(np.int64)
            continue
        qder = np.rint(np.where(good, scaled, 0.0)).astype(np.int64)
        T[rs] = np.where(basis, T[rs] + qder, T[rs])
        unrecoverable = basis & ~good
        t.null.T[rs] |= unrecoverable
        lost += int(unrecoverable.any(axis=0).sum())
    return lost


def _span(idx) -> slice | np.ndarray:
    """``idx`` as a slice when it is a run of consecutive indices (a view, not a copy)."""
    idx = np.asarray(idx, dtype=np.int64)
    if len(idx) and np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx))):
        return slice(int(idx[0]), int(idx[0]) + len(idx))
    return idx


def _rows_frame(r: _Rows, layout_id: int) -> pl.DataFrame:
    stream = r.stream
    series = [_column(f, r.ints[:, c], r.null[:, c], r.special[c], inplace=True)
              for c, f in enumerate(stream.fields)]  # r.ints is not read after its frame
    if "time [s]" in [s.name for s in series]:
        counts = np.zeros(len(r.ints) + 1, np.int32)
        for row, texts in r.problems.items():
            counts[row + 1] = len(texts)
        texts = [t.encode() for row in sorted(r.problems) for t in r.problems[row]]
        lists = pa.ListArray.from_arrays(_arrow_int32(np.cumsum(counts, dtype=np.int32)), _arrow_strings(texts))
        series.append(pl.from_arrow(lists).alias("problems"))
    series.append(pl.Series(f"thin_k.t{stream.tier}", r.ks, dtype=pl.Int32))
    if stream.tier == 0:
        series.append(pl.Series("layout_id", np.full(len(r.ints), layout_id, np.int64)))
    return pl.DataFrame(series)


# Arrow arrays built from their buffers: ``pa.array`` imports pandas (a quarter of a second of
# every decode command) to check whether its input is a pandas object.
def _arrow_int32(values: np.ndarray) -> pa.Array:
    values = np.ascontiguousarray(values, np.int32)
    return pa.Array.from_buffers(pa.int32(), len(values), [None, pa.py_buffer(values)])


def _arrow_strings(encoded: list[bytes]) -> pa.Array:
    """UTF-8 ``encoded`` texts as an Arrow string array."""
    offsets = np.zeros(len(encoded) + 1, np.int32)
    np.cumsum([len(b) for b in encoded], out=offsets[1:])
    return pa.Array.from_buffers(pa.string(), len(encoded),
                                 [None, pa.py_buffer(offsets), pa.py_buffer(b"".join(encoded))])


# -- the decoder ----------------------------------------------------------------------------


def decode(
    inputs: Iterable[Path | str] | None = None,
    packets_in: Iterable[tuple[str, bytes]] | None = None,
    layouts: Sequence[PacketLayout] = (),
) -> Decoded:
    """Decode packet files (or in-memory ``(name, bytes)`` pairs); never raises on damage.

    ``layouts``: layouts whose meta packets may not have been received (``--layout``).
    """
    sources = list(packets_in or ()) + list(iter_inputs(inputs or ()))
    T, damaged = read_packets(sources)
    known = {layout.layout_id: layout for layout in layouts}
    for j in np.flatnonzero(T.version != SCHEMA_VERSION).tolist():
        v = int(T.version[j])
        damaged.append(T.damaged(j, (
            f"schema version {v} is newer than this decoder's {SCHEMA_VERSION}; upgrade the ground software"
            if v > SCHEMA_VERSION else
            f"schema version {v} is not the wire schema {SCHEMA_VERSION} this decoder reads")))
    current = np.flatnonzero(T.version == SCHEMA_VERSION)
    known.update(_read_meta(T, current))
    live, duplicates = unique(T, current)
    # every packet of a known layout on one of its APIDs; the rest are listed (input order)
    fits = np.zeros(len(live), bool)
    for lid, L in known.items():
        fits |= (T.layout_id[live] == lid) & np.isin(T.apid[live], list(L.apids))
    apids = {a: lid for lid, L in known.items() for a in L.apids}
    for j in live[~fits].tolist():
        apid, lid = int(T.apid[j]), int(T.layout_id[j])
        if lid not in known:
            why = (f"unknown layout id 0x{lid:08x}: its meta packets were not received "
                   "(pass --layout LAYOUT.json)") if apid in apids else (
                   f"foreign APID 0x{apid:03x}: not a stream of any known layout "
                   f"({sorted(hex(a) for a in apids)})")
        else:
            why = f"foreign APID 0x{apid:03x} for layout 0x{lid:08x}"
        damaged.append(T.damaged(j, why))
    keep = live[fits]
    gaps = sequence_gaps(T, keep, known)
    frames, events, thinning = [], [], []
    unrecoverable = 0
    columns: dict[str, dict[str, Any]] = {}
    dctx = wire.tier_decompressor()
    for layout_id, L in known.items():
        mine = keep[T.layout_id[keep] == layout_id]
        stream_rows = []
        for stream in L.streams:
            rows = mine[T.apid[mine] == stream.apid]
            rows = rows[np.lexsort((T.seq[rows], T.time_s[rows]))]  # by time, then seq (stable)
            bodies, used, bad = _decompress(T, rows, dctx)
            damaged += bad
            for f in stream.fields:
                columns.setdefault(column_name(f), {"field": f.name, "unit": f.unit, "tier": stream.tier,
                                                     "step": f.step, "kind": f.kind,
                                                     "signal": f.signal, "residual": f.residual})
            ud, _ = T.user_data(used)
            heads = T.arr[ud[:, None] + np.arange(wire.TIER_HEADER.size)].astype(np.int64)
            codes = downlink_prefix.tables(stream.fields)
            bulk, bad = _parse_bodies(bodies, heads, T.time_s[used], len(stream.fields),
                                      wire.head_bases(stream.fields),
                                      codes)
            damaged += [T.damaged(used[k], why) for k, why in bad]
            if bulk is None:
                continue
            windows: dict[int, Thinning] = {}
            for j in np.flatnonzero(bulk.k > 1):
                w = windows.get(int(bulk.window_first_cycle[j]))
                kept = int(bulk.n[j]) + (w.kept if w else 0)
                windows[int(bulk.window_first_cycle[j])] = Thinning(
                    stream.apid, stream.tier, int(bulk.window_first_cycle[j]),
                    int(bulk.window_records[j]), int(bulk.k[j]), kept)
            thinning += windows.values()
            stream_rows.append(_stream_rows(stream, bulk))
        unrecoverable += _restore_observation(L, stream_rows)
        tier_frames = [_rows_frame(r, layout_id) for r in stream_rows]
        if tier_frames:
            same = all(np.array_equal(r.cycles, stream_rows[0].cycles) for r in stream_rows)
            if same:  # every tier holds the same cycles in the same order: no join needed
                joined = pl.concat([tier_frames[0]] + [f.drop("cycle") for f in tier_frames[1:]],
                                   how="horizontal")
            else:
                joined = tier_frames[0]
                for f in tier_frames[1:]:
                    joined = joined.join(f, on="cycle", how="full", coalesce=True)
            frames.append(joined)
        events += _events([T.packet(j) for j in mine[T.apid[mine] == L.events_apid].tolist()], damaged)
    decisions = pl.concat(frames, how="diagonal_relaxed") if frames else pl.DataFrame()
    if "time [s]" in decisions.columns and not _in_order(decisions):
        decisions = decisions.sort(["time [s]", "cycle"], nulls_last=True)
    events_df = pl.DataFrame(events, schema={"time [s]": pl.Float64, "kind": pl.String,
                                             "detail": pl.String, "apid": pl.Int64,
                                             "seq": pl.Int64}, orient="row")
    return Decoded(decisions, events_df, dict(known),
                   [{"name": k, **v} for k, v in columns.items()], damaged, gaps, thinning,
                   duplicates, len(T), unrecoverable)


def _in_order(df: pl.DataFrame) -> bool:
    """True when the rows already run by time, then cycle, with no null time (no sort needed)."""
    t, c = df["time [s]"], df["cycle"]
    if t.null_count() or c.null_count():
        return False
    tn, cn = t.to_numpy(), c.to_numpy()
    dt = np.diff(tn)
    return bool(not np.isnan(tn).any() and (dt >= 0).all() and (cn[1:][dt == 0] > cn[:-1][dt == 0]).all())


def _decompress(
    table: PacketTable, rows: np.ndarray, dctx: zstandard.ZstdDecompressor,
) -> tuple[list[bytes], np.ndarray, list[Damaged]]:
    """The decision-tier bodies of ``rows`` (in order), the rows they came from, and the rows
    that could not be decompressed (no tier header, damaged frame)."""
    ud, ue = table.user_data(rows)
    view = memoryview(table.buf)
    bodies: list[bytes] = []
    used: list[int] = []
    bad: list[Damaged] = []
    for j, start, end in zip(rows.tolist(), (ud + wire.TIER_HEADER.size).tolist(), ue.tolist(), strict=True):
        if end < start:
            bad.append(table.damaged(j, f"payload damaged: {end - start + wire.TIER_HEADER.size} bytes of "
                                        "user data, no tier header"))
            continue
        try:
            bodies.append(dctx.decompress(view[start:end], max_output_size=MAX_BODY))
            used.append(j)
        except Exception as exc:  # noqa: BLE001 - a bad payload is reported, never raised
            bad.append(table.damaged(j, f"payload damaged: {exc}"))
    return bodies, np.array(used, np.int64), bad


def _events(packets: list[Packet], damaged: list[Damaged]) -> list[tuple]:
    rows = []
    dctx = zstandard.ZstdDecompressor()
    for p in packets:
        try:
            text = dctx.decompress(p.user_data[1:], max_output_size=MAX_BODY).decode()
            for line in text.splitlines():
                e = json.loads(line)
                t = e.get("time_s")
                rows.append((float(t) if isinstance(t, int | float) else None, str(e.get("kind")),
                             json.dumps(e.get("detail"), sort_keys=True), p.apid, p.seq))
        except Exception as exc:  # noqa: BLE001
            damaged.append(Damaged(p.source, p.offset, len(p.raw), p.apid, p.seq,
                                   f"payload damaged: {exc}"))
    return rows


def write_tables(decoded: Decoded, out: Path) -> dict[str, Path]:
    """Write the decision table, the events table and the sidecar schema beside ``out``."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    events = out.with_name(out.stem + ".events.parquet")
    schema = out.with_name(out.stem + ".schema.json")
    decoded.decisions.write_parquet(out)
    decoded.events.write_parquet(events)
    sidecar = {
        "decisions": out.name,
        "events": events.name,
        "columns": decoded.columns,
        "layouts": {f"0x{k:08x}": json.loads(v.canonical_json()) for k, v in decoded.layouts.items()},
        "report": decoded.report(),
    }
    schema.write_text(json.dumps(sidecar, indent=1, default=str))
    return {"decisions": out, "events": events, "schema": schema}
