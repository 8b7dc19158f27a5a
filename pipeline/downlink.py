"""Ground decoder: downlink packet files -> tidy tables (polars), never crashing on damage.

:func:`decode` reads packet files or directories (one packet per file, or concatenated
streams), checks every packet's CRC, learns the layouts from the meta packets (or from
``layouts=``), and decodes every intact decision-tier packet column-wise, vectorised across
packets, into one row per decision cycle. Damaged input never raises: each damaged packet or
byte run is listed with its reason (truncated, CRC mismatch, foreign APID, newer schema,
unknown layout, payload damaged), duplicates are decoded once and counted, sequence gaps are
listed per APID, and the thinning each window went through is listed per tier.

Decoded columns carry their units in their names (``tlm.RW1_SPEED [rpm]``, ``time [s]``,
``obs.battery_charge_fraction [1]``); :func:`write_tables` also writes a sidecar schema JSON.
"""

from __future__ import annotations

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
from spacepackets.ccsds.spacepacket import SequenceFlags, SpacePacketHeader

from flight_bundle.downlink import wire
from schemas.errors import ConfigError, PacketError, Problem
from schemas.packet import SCHEMA_VERSION, FieldSpec, PacketConfig, PacketLayout, StreamLayout

ZSTD_MAGIC = b"\x28\xb5\x2f\xfd"
MAX_BODY = 1 << 24


@dataclass(frozen=True)
class Packet:
    """One CRC-valid packet as read from the input."""

    source: str
    offset: int
    apid: int
    seq: int
    seq_flags: int
    time_s: float
    version: int
    layout_id: int
    user_data: bytes
    raw: bytes


@dataclass(frozen=True)
class Damaged:
    """A packet (or run of bytes) that could not be decoded, and why."""

    source: str
    offset: int
    length: int
    apid: int | None
    seq: int | None
    reason: str


@dataclass(frozen=True)
class Gap:
    """Packets missing from one APID's sequence between two received ones."""

    apid: int
    stream: str
    after_seq: int
    before_seq: int
    missing: int
    after_time_s: float
    before_time_s: float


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

    def report(self) -> dict[str, Any]:
        return {
            "packets": self.packets,
            "decision_rows": self.decisions.height,
            "event_rows": self.events.height,
            "duplicates": self.duplicates,
            "damaged": [asdict(d) for d in self.damaged],
            "gaps": [asdict(g) for g in self.gaps],
            "thinning": [{**asdict(t), "thinned": t.thinned} for t in self.thinning],
        }


# -- reading ------------------------------------------------------------------------------


def iter_inputs(inputs: Iterable[Path | str]) -> Iterable[tuple[str, bytes]]:
    """(name, bytes) of every packet file under the inputs (hidden files skipped)."""
    for item in inputs:
        path = Path(item)
        files = sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]
        for p in files:
            if any(part.startswith(".") for part in p.relative_to(path).parts) and path.is_dir():
                continue
            if p.suffix in (".json", ".parquet", ".png"):
                continue
            try:
                yield str(p), p.read_bytes()
            except OSError as exc:
                yield str(p), exc  # type: ignore[misc]


def _header(data: bytes, pos: int) -> tuple[int, int, int, int, int] | None:
    """(apid, seq, flags, total length, secondary flag) of the header at pos, None if short."""
    if len(data) - pos < wire.PRIMARY_LEN:
        return None
    h = SpacePacketHeader.unpack(data[pos : pos + wire.PRIMARY_LEN])
    return h.apid, h.seq_count, int(h.seq_flags), h.packet_len, int(h.sec_header_flag)


def _valid_at(data: bytes, pos: int) -> bool:
    head = _header(data, pos)
    if head is None or data[pos] >> 5 != 0 or not head[4]:
        return False
    end = pos + head[3]
    return end <= len(data) and wire.crc16(data[pos : end - 2]) == int.from_bytes(
        data[end - 2 : end], "big"
    )


def split_packets(source: str, data: bytes) -> tuple[list[Packet], list[Damaged]]:
    """Every packet in one file or stream; damaged runs are skipped to the next valid packet."""
    packets: list[Packet] = []
    damaged: list[Damaged] = []
    pos = 0
    n = len(data)
    while pos < n:
        head = _header(data, pos)
        if head is None or n - pos < wire.OVERHEAD:
            damaged.append(Damaged(source, pos, n - pos, None, None,
                                   f"truncated: {n - pos} trailing bytes, less than a packet header"))
            break
        apid, seq, flags, total, sec = head
        end = pos + total
        reason = None
        if end > n:
            reason = f"truncated: header says {total} bytes, {n - pos} remain"
        elif not sec or total < wire.OVERHEAD:
            reason = "no secondary header: not a packet of this downlink"
        elif wire.crc16(data[pos : end - 2]) != int.from_bytes(data[end - 2 : end], "big"):
            reason = "CRC mismatch (flipped bits)"
        if reason is None:
            coarse, fine, version, layout_id = wire.SECONDARY.unpack_from(data, pos + wire.PRIMARY_LEN)
            start = pos + wire.PRIMARY_LEN + wire.SECONDARY_LEN
            packets.append(Packet(source, pos, apid, seq, flags, coarse + fine / 65536.0, version,
                                  layout_id, data[start : end - 2], data[pos:end]))
            pos = end
            continue
        # Trust the length if a valid packet (or the end) follows; else resynchronise.
        nxt = end if end == n or (end < n and _valid_at(data, end)) else None
        if nxt is None:
            nxt = next((p for p in range(pos + 1, n - wire.OVERHEAD + 1) if _valid_at(data, p)), n)
        damaged.append(Damaged(source, pos, nxt - pos, apid, seq, reason))
        pos = nxt
    return packets, damaged


# -- meta: layouts and dictionaries ---------------------------------------------------------


def _read_meta(packets: list[Packet]) -> dict[int, tuple[PacketLayout, bytes | None]]:
    """Layouts announced in meta packets, by layout id (segments reassembled by seq)."""
    found: dict[int, tuple[PacketLayout, bytes | None]] = {}
    by_apid: dict[tuple[int, int], list[Packet]] = {}
    for p in packets:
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


def _parse_meta(data: bytes, apid: int, layout_id: int) -> tuple[PacketLayout, bytes | None] | None:
    try:
        blob = zstandard.ZstdDecompressor().decompress(data, max_output_size=MAX_BODY)
        (n,) = struct.unpack_from(">I", blob)
        layout = PacketLayout.model_validate_json(blob[4 : 4 + n])
    except Exception:  # noqa: BLE001 - any failure means "not a meta packet"
        return None
    if layout.layout_id != layout_id or layout.meta_apid != apid:
        return None
    return layout, (blob[4 + n :] or None)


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


def load_layout(path: Path) -> tuple[PacketLayout, bytes | None]:
    """A layout JSON file (``pipeline downlink decode --layout``), with ``.zdict`` beside it.

    Raises:
        PacketError: the file is missing or not a packet layout.
    """
    path = Path(path)
    try:
        layout = PacketLayout.model_validate_json(path.read_bytes())
    except (OSError, ValueError) as exc:
        raise PacketError(f"{path}: not a downlink packet layout ({exc})") from exc
    zdict = path.with_suffix(".zdict")
    return layout, (zdict.read_bytes() if zdict.exists() else None)


# -- column decoding ------------------------------------------------------------------------


@dataclass
class _Body:
    n: int
    heads: np.ndarray  # min(2, n) x cols
    orders: np.ndarray  # cols
    coefs: np.ndarray  # cols (2.0 where not a sinusoid)
    resid: np.ndarray  # (n - heads) x cols
    specials: list[tuple[int, int, int, float]]
    strings: list
    k: int
    window_first_cycle: int
    window_records: int


_WIDTH_OF = {0: 0, 1: 1, 2: 2, 3: 4, 4: 8}


def _parse_body(p: Packet, stream: StreamLayout, dctx: zstandard.ZstdDecompressor) -> _Body:
    flags, k, wfc, wn = wire.TIER_HEADER.unpack_from(p.user_data)
    body = dctx.decompress(p.user_data[wire.TIER_HEADER.size :], max_output_size=MAX_BODY)
    n, cols, bflags = wire._BODY_HEAD.unpack_from(body)
    if n < 1 or cols != len(stream.fields):
        raise ValueError(f"bad body header n={n} columns={cols} (layout has {len(stream.fields)})")
    pos = wire._BODY_HEAD.size
    codes = np.frombuffer(body, np.uint8, cols, pos).astype(np.int64)
    pos += cols
    orders = codes & 3
    wcode = codes >> 2
    if (wcode > 4).any():
        raise ValueError("bad column width code")
    widths = np.array([_WIDTH_OF[int(c)] for c in wcode])
    sine = orders == wire.ORDER_SINE
    coefs = np.full(cols, 2.0)
    ns = int(sine.sum())
    coefs[sine] = np.frombuffer(body, "<f8", ns, pos)
    pos += 8 * ns
    heads = min(wire.HEADS, n)
    hb = np.frombuffer(body, np.uint8, 8 * heads * cols, pos)
    pos += 8 * heads * cols
    head = wire.unzigzag(np.ascontiguousarray(hb.reshape(8, -1).T).view("<u8").reshape(-1))
    m = n - heads
    resid = np.zeros((m, cols), np.int64)
    for w in wire.WIDTHS[1:]:
        sel = np.flatnonzero(widths == w)
        if len(sel) and m:
            size = w * len(sel) * m
            block = np.frombuffer(body, np.uint8, size, pos)
            pos += size
            u = np.ascontiguousarray(block.reshape(w, len(sel), m).transpose(2, 1, 0))
            resid[:, sel] = wire.unzigzag(u.view(f"<u{w}").reshape(m, len(sel)).astype(np.uint64))
    if pos > len(body):
        raise ValueError(f"body is {len(body)} bytes, too short for {n} rows")
    specials: list[tuple[int, int, int, float]] = []
    if bflags & 1:
        (count,) = struct.unpack_from("<H", body, pos)
        pos += 2
        for _ in range(count):
            r, c, code = struct.unpack_from("<HHB", body, pos)
            pos += 5
            v = float("nan")
            if code == wire.RAW:
                (v,) = struct.unpack_from("<d", body, pos)
                pos += 8
            if r >= n or c >= cols:
                raise ValueError(f"special cell ({r}, {c}) outside {n}x{cols}")
            specials.append((r, c, code, v))
    strings: list = []
    if bflags & 2:
        (length,) = struct.unpack_from("<I", body, pos)
        strings = json.loads(body[pos + 4 : pos + 4 + length])
    return _Body(n, head.reshape(heads, cols), orders, coefs, resid, specials, strings, k, wfc, wn)


def _segment_cumsum(x: np.ndarray, starts: np.ndarray, pk: np.ndarray) -> np.ndarray:
    cs = np.cumsum(x, axis=0)
    return cs - (cs[starts] - x[starts])[pk]


def _decode_stream(bodies: list[_Body], cols: int) -> tuple[np.ndarray, np.ndarray]:
    """Int matrix (rows x columns) of every body of one stream, and each row's packet index.

    Vectorised across all packets: the offset, delta and straight-line predictors are undone
    with segmented cumulative sums over the whole stream at once; the sinusoid predictor (a
    recurrence through a rounding) runs row by row, but across every packet and column at once.
    """
    ns = np.array([b.n for b in bodies], dtype=np.int64)
    total = int(ns.sum())
    starts = np.concatenate(([0], np.cumsum(ns)[:-1]))
    pk = np.repeat(np.arange(len(bodies)), ns)
    i = np.arange(total) - starts[pk]  # row within its packet
    R = np.zeros((total, cols), np.int64)
    R[i >= 2] = np.concatenate([b.resid for b in bodies])
    q0 = np.stack([b.heads[0] for b in bodies])  # packets x cols
    q1 = np.stack([b.heads[1] if b.n > 1 else b.heads[0] for b in bodies])
    orders = np.stack([b.orders for b in bodies])[pk]
    first, second = (i == 0)[:, None], (i == 1)[:, None]
    with np.errstate(over="ignore"):
        # offset from the first value
        V = np.where(first, q0[pk], np.where(second, q1[pk], R + q0[pk]))
        # previous value: q_i = q_1 + sum r (rows >= 2)
        X = np.where(first, 0, np.where(second, q1[pk], R))
        delta = np.where(first, q0[pk], _segment_cumsum(X, starts, pk))
        V = np.where(orders == wire.ORDER_DELTA, delta, V)
        # straight line: slope d_i = d_1 + sum r, then q_i = q_0 + sum d
        D = _segment_cumsum(np.where(first, 0, np.where(second, q1[pk] - q0[pk], R)), starts, pk)
        line = _segment_cumsum(np.where(first, q0[pk], D), starts, pk)
        V = np.where(orders == wire.ORDER_DELTA2, line, V)
        sine = np.array([b.orders == wire.ORDER_SINE for b in bodies])
        if sine.any():
            P, C = np.nonzero(sine)
            coef = np.array([bodies[p].coefs[c] for p, c in zip(P, C, strict=True)])
            for r in range(2, int(ns[P].max())):
                act = ns[P] > r
                rows, cc = starts[P[act]] + r, C[act]
                V[rows, cc] = R[rows, cc] + wire.sine_predict(V[rows - 1, cc], V[rows - 2, cc],
                                                              coef[act])
    return V, pk


def _column(spec: FieldSpec, ints: np.ndarray, null: np.ndarray, special: dict) -> pl.Series:
    name = column_name(spec)
    if spec.kind == "enum":
        choices = np.array(list(spec.choices), dtype=object)
        ok = (ints >= 0) & (ints < len(choices)) & ~null
        values = np.where(ok, choices[np.clip(ints, 0, len(choices) - 1)], None)
        return pl.Series(name, values.tolist(), dtype=pl.String)
    if spec.kind == "int":
        return pl.from_arrow(pa.array(ints, mask=null)).alias(name)
    values = ints * spec.step
    for row, v in special.items():
        values[row] = v
    return pl.from_arrow(pa.array(values, mask=null)).alias(name)


def column_name(spec: FieldSpec) -> str:
    """Column name with its unit: ``tlm.RW1_SPEED [rpm]``, ``time [s]``; keys stay bare."""
    if spec.name == "time_s":
        return "time [s]"
    if spec.kind in ("enum", "int"):
        return spec.name
    return f"{spec.name} [{spec.unit}]"


def _stream_frame(stream: StreamLayout, bodies: list[_Body], layout_id: int) -> pl.DataFrame:
    cols = len(stream.fields)
    ints, pk = _decode_stream(bodies, cols)
    starts = np.concatenate(([0], np.cumsum([b.n for b in bodies])[:-1]))
    null = np.zeros(ints.shape, bool)
    special: list[dict[int, float]] = [{} for _ in range(cols)]
    problems: dict[int, list[str]] = {}
    for j, b in enumerate(bodies):
        for r, c, code, v in b.specials:
            row = int(starts[j]) + r
            if code == wire.MISSING:
                null[row, c] = True
            else:
                special[c][row] = {wire.NAN: np.nan, wire.POS_INF: np.inf,
                                   wire.NEG_INF: -np.inf}.get(code, v)
        for r, texts in b.strings:
            if 0 <= r < b.n:
                problems[int(starts[j]) + r] = [str(t) for t in texts]
    series = [_column(f, ints[:, c], null[:, c], special[c]) for c, f in enumerate(stream.fields)]
    if "time [s]" in [s.name for s in series]:
        counts = np.zeros(len(ints) + 1, np.int32)
        for row, texts in problems.items():
            counts[row + 1] = len(texts)
        texts = [t for row in sorted(problems) for t in problems[row]]
        offsets = pa.array(np.cumsum(counts, dtype=np.int32))
        lists = pa.ListArray.from_arrays(offsets, pa.array(texts, pa.string()))
        series.append(pl.from_arrow(lists).alias("problems"))
    ks = np.array([b.k for b in bodies])[pk]
    series.append(pl.Series(f"thin_k.t{stream.tier}", ks, dtype=pl.Int32))
    if stream.tier == 0:
        series.append(pl.Series("layout_id", np.full(len(ints), layout_id, np.int64)))
    return pl.DataFrame(series)


# -- the decoder ----------------------------------------------------------------------------


def decode(
    inputs: Iterable[Path | str] | None = None,
    packets_in: Iterable[tuple[str, bytes]] | None = None,
    layouts: Sequence[tuple[PacketLayout, bytes | None]] = (),
) -> Decoded:
    """Decode packet files (or in-memory ``(name, bytes)`` pairs); never raises on damage."""
    packets: list[Packet] = []
    damaged: list[Damaged] = []
    sources = list(packets_in or ()) + list(iter_inputs(inputs or ()))
    for name, data in sources:
        if isinstance(data, Exception):
            damaged.append(Damaged(name, 0, 0, None, None, f"unreadable: {data}"))
            continue
        got, bad = split_packets(name, data)
        packets += got
        damaged += bad
    known = {L.layout_id: (L, d) for L, d in layouts}
    current = [p for p in packets if p.version == SCHEMA_VERSION]
    for p in packets:
        if p.version > SCHEMA_VERSION:
            damaged.append(Damaged(p.source, p.offset, len(p.raw), p.apid, p.seq,
                                   f"schema version {p.version} is newer than this decoder's "
                                   f"{SCHEMA_VERSION}; upgrade the ground software"))
        elif p.version < SCHEMA_VERSION:
            damaged.append(Damaged(p.source, p.offset, len(p.raw), p.apid, p.seq,
                                   f"schema version {p.version} is older than this decoder's "
                                   f"{SCHEMA_VERSION}; decode it with the release that wrote it"))
    known.update(_read_meta(current))
    apids = {a: lid for lid, (L, _) in known.items() for a in L.apids}
    seen: dict[tuple[int, int, bytes], Packet] = {}
    duplicates = 0
    keep: list[Packet] = []
    for p in current:
        key = (p.apid, p.seq, p.raw)
        if key in seen:
            duplicates += 1
            continue
        seen[key] = p
        if p.layout_id not in known:
            why = (f"unknown layout id 0x{p.layout_id:08x}: its meta packets were not received "
                   "(pass --layout LAYOUT.json)") if p.apid in apids else (
                   f"foreign APID 0x{p.apid:03x}: not a stream of any known layout "
                   f"({sorted(hex(a) for a in apids)})")
            damaged.append(Damaged(p.source, p.offset, len(p.raw), p.apid, p.seq, why))
            continue
        if p.apid not in known[p.layout_id][0].apids:
            damaged.append(Damaged(p.source, p.offset, len(p.raw), p.apid, p.seq,
                                   f"foreign APID 0x{p.apid:03x} for layout 0x{p.layout_id:08x}"))
            continue
        keep.append(p)
    gaps = _gaps(keep, known)
    frames, events, thinning = [], [], []
    columns: dict[str, dict[str, Any]] = {}
    for layout_id, (L, zdict) in known.items():
        dctx = zstandard.ZstdDecompressor()
        dctx_dict = zstandard.ZstdDecompressor(dict_data=zstandard.ZstdCompressionDict(zdict)) if zdict else None
        tier_frames = []
        for stream in L.streams:
            bodies: list[tuple[float, int, _Body]] = []
            for p in keep:
                if p.layout_id != layout_id or p.apid != stream.apid:
                    continue
                try:
                    use = dctx_dict if p.user_data[0] & wire.FLAG_DICT else dctx
                    if use is None:
                        raise ValueError("compressed with a dictionary the layout does not carry")
                    bodies.append((p.time_s, p.seq, _parse_body(p, stream, use)))
                except Exception as exc:  # noqa: BLE001 - a bad payload is reported, never raised
                    damaged.append(Damaged(p.source, p.offset, len(p.raw), p.apid, p.seq,
                                           f"payload damaged: {exc}"))
            for f in stream.fields:
                columns.setdefault(column_name(f), {"field": f.name, "unit": f.unit, "tier": stream.tier,
                                                     "step": f.step, "kind": f.kind,
                                                     "signal": f.signal})
            if not bodies:
                continue
            bodies.sort(key=lambda x: (x[0], x[1]))
            bs = [b for _, _, b in bodies]
            windows: dict[int, Thinning] = {}
            for b in bs:
                if b.k > 1:
                    w = windows.get(b.window_first_cycle)
                    kept = b.n + (w.kept if w else 0)
                    windows[b.window_first_cycle] = Thinning(stream.apid, stream.tier,
                                                             b.window_first_cycle,
                                                             b.window_records, b.k, kept)
            thinning += windows.values()
            tier_frames.append(_stream_frame(stream, bs, layout_id).unique("cycle", keep="first",
                                                                           maintain_order=True))
        if tier_frames:
            joined = tier_frames[0]
            for f in tier_frames[1:]:
                joined = joined.join(f, on="cycle", how="full", coalesce=True)
            frames.append(joined)
        events += _events(keep, L, layout_id, damaged)
    decisions = pl.concat(frames, how="diagonal_relaxed") if frames else pl.DataFrame()
    if "time [s]" in decisions.columns:
        decisions = decisions.sort(["time [s]", "cycle"], nulls_last=True)
    events_df = pl.DataFrame(events, schema={"time [s]": pl.Float64, "kind": pl.String,
                                             "detail": pl.String, "apid": pl.Int64,
                                             "seq": pl.Int64}, orient="row")
    return Decoded(decisions, events_df, {k: v[0] for k, v in known.items()},
                   [{"name": k, **v} for k, v in columns.items()], damaged, gaps, thinning,
                   duplicates, len(packets))


def _events(keep, L: PacketLayout, layout_id: int, damaged: list[Damaged]) -> list[tuple]:
    rows = []
    dctx = zstandard.ZstdDecompressor()
    for p in keep:
        if p.layout_id != layout_id or p.apid != L.events_apid:
            continue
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


def _gaps(packets: list[Packet], known: dict) -> list[Gap]:
    names = {}
    for L, _ in known.values():
        names.update({s.apid: f"tier {s.tier}" for s in L.streams})
        names[L.events_apid], names[L.meta_apid] = "events", "meta"
    by_apid: dict[int, list[Packet]] = {}
    for p in packets:
        by_apid.setdefault(p.apid, []).append(p)
    gaps = []
    for apid, group in sorted(by_apid.items()):
        group.sort(key=lambda p: (p.time_s, p.seq))
        for a, b in zip(group, group[1:], strict=False):
            diff = (b.seq - a.seq) % wire.SEQ_MODULO
            if diff > 1:
                gaps.append(Gap(apid, names.get(apid, "?"), a.seq, b.seq, diff - 1, a.time_s, b.time_s))
    return gaps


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
