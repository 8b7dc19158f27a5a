"""Reading downlink packets: files, CCSDS headers and CRCs, damage, duplicates and gaps.

:func:`read_packets` turns the input files (or in-memory ``(name, bytes)`` pairs) into a
:class:`PacketTable` of every CRC-valid packet, listing what is damaged; :func:`unique` and
:func:`sequence_gaps` work on its rows. The payloads are read by :mod:`pipeline.downlink.decode`.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from flight_bundle.downlink import wire


class Packet(NamedTuple):
    """One CRC-valid packet as read from the input (a tuple: cheap to make per packet)."""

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
    run_id: int = 0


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
    run: int = 0  # index into Decoded.runs: the directory the packets came from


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


_PRIMARY = struct.Struct(">HHH")
_SECONDARY_AT = struct.Struct(">6x" + wire.SECONDARY.format.lstrip(">"))  # after the primary
_DATA_AT = wire.PRIMARY_LEN + wire.SECONDARY_LEN


def _header(data: bytes, pos: int) -> tuple[int, int, int, int, int] | None:
    """(apid, seq, flags, total length, secondary flag) of the header at pos, None if short.

    The CCSDS 133.0-B primary header unpacked with one struct call: the spacepackets
    library writes the headers onboard; reading them back field by field through it costs
    more than the rest of decoding a packet.
    """
    if len(data) - pos < wire.PRIMARY_LEN:
        return None
    word, seq, length = _PRIMARY.unpack_from(data, pos)
    return (word & wire.APID_MASK, seq & wire.SEQ_COUNT_MASK, seq >> wire.SEQ_FLAGS_SHIFT,
            length + wire.LENGTH_BEYOND_FIELD, bool(word & wire.SECONDARY_HEADER_FLAG))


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
    if n >= wire.OVERHEAD:  # fast path: the file is one intact packet (the outbox's layout)
        word, seq, length = _PRIMARY.unpack_from(data)
        if (length + wire.LENGTH_BEYOND_FIELD == n and word & wire.SECONDARY_HEADER_FLAG
                and wire.crc16(data[: -wire.CRC_LEN]) == int.from_bytes(data[-wire.CRC_LEN :], "big")):
            coarse, fine, version, layout_id, run_id = _SECONDARY_AT.unpack_from(data)
            return [Packet(source, 0, word & wire.APID_MASK, seq & wire.SEQ_COUNT_MASK, seq >> wire.SEQ_FLAGS_SHIFT,
                           coarse + fine / wire.FINE_PER_S, version, layout_id, data[_DATA_AT : -wire.CRC_LEN],
                           data, run_id)], damaged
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
            coarse, fine, version, layout_id, run_id = wire.SECONDARY.unpack_from(data, pos + wire.PRIMARY_LEN)
            start = pos + wire.PRIMARY_LEN + wire.SECONDARY_LEN
            packets.append(Packet(source, pos, apid, seq, flags, coarse + fine / wire.FINE_PER_S, version,
                                  layout_id, data[start : end - 2], data[pos:end], run_id))
            pos = end
            continue
        # Resynchronise on the first valid packet after this one. The damaged header's length
        # is not trusted: a flipped length bit can point past an intact packet to a later one.
        nxt = next((p for p in range(pos + 1, n - wire.OVERHEAD + 1) if _valid_at(data, p)), n)
        damaged.append(Damaged(source, pos, nxt - pos, apid, seq, reason))
        pos = nxt
    return packets, damaged


@dataclass
class PacketTable:
    """Every CRC-valid packet of the input as arrays over one buffer, in input order.

    Row j is ``buf[start[j]:end[j]]`` (primary header to CRC), read from ``names[src[j]]`` at
    byte ``offset[j]``. The decoder's checks, de-duplication, grouping and ordering of packets
    are array operations over it; a :class:`Packet` is made only for the few rows that need
    one (meta, events): per packet, Python costs more than decoding its body.
    """

    buf: bytes
    arr: np.ndarray  # buf as uint8
    start: np.ndarray
    end: np.ndarray
    apid: np.ndarray
    seq: np.ndarray
    flags: np.ndarray
    time_s: np.ndarray
    version: np.ndarray
    layout_id: np.ndarray
    run_id: np.ndarray
    src: np.ndarray
    offset: np.ndarray
    names: list[str]

    def __len__(self) -> int:
        return len(self.start)

    def packet(self, j: int) -> Packet:
        raw = self.buf[int(self.start[j]) : int(self.end[j])]
        return Packet(self.names[self.src[j]], int(self.offset[j]), int(self.apid[j]), int(self.seq[j]),
                      int(self.flags[j]), float(self.time_s[j]), int(self.version[j]),
                      int(self.layout_id[j]), raw[_DATA_AT:-2], raw, int(self.run_id[j]))

    def damaged(self, j: int, reason: str) -> Damaged:
        return Damaged(self.names[self.src[j]], int(self.offset[j]), int(self.end[j] - self.start[j]),
                       int(self.apid[j]), int(self.seq[j]), reason)

    def user_data(self, rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Where each row's user data starts and ends in ``buf``."""
        return self.start[rows] + _DATA_AT, self.end[rows] - wire.CRC_LEN


def read_packets(sources: Sequence[tuple[str, Any]]) -> tuple[PacketTable, list[Damaged]]:
    """The packets of every source, and the damaged runs and unreadable sources.

    A source that is exactly one intact packet (the outbox's one packet per file) is checked
    with the others as arrays: the headers of all of them read at once, the CRCs per file
    with ``binascii``. Any other source goes through :func:`split_packets`.
    """
    damaged: list[Damaged] = []
    binary = (bytes, bytearray)  # by type: isinstance over a union type is several times slower
    idx = [j for j, (_, d) in enumerate(sources) if type(d) in binary and len(d) >= wire.OVERHEAD]
    datas = [sources[j][1] for j in idx]
    joined = b"".join(datas)
    buf = np.frombuffer(joined, np.uint8)
    lens = np.fromiter(map(len, datas), np.int64, len(datas))
    starts = np.concatenate(([0], np.cumsum(lens)[:-1])).astype(np.int64)
    ends = starts + lens
    raw = buf[starts[:, None] + np.arange(_DATA_AT)] if idx else np.zeros((0, _DATA_AT), np.uint8)
    h = np.ascontiguousarray(raw).view(wire.HEADER_FIELDS)[:, 0]
    word, seq = h["id"].astype(np.int64), h["sequence"].astype(np.int64)
    view = memoryview(joined)
    crc = np.fromiter((wire.crc16(view[a:b]) for a, b in zip(starts.tolist(), (ends - wire.CRC_LEN).tolist(),
                                                               strict=True)), np.int64, len(idx))
    stored = buf[ends - 2].astype(np.int64) << 8 | buf[ends - 1] if idx else np.zeros(0, np.int64)
    ok = ((h["data_length"].astype(np.int64) + wire.LENGTH_BEYOND_FIELD == lens)
          & (word & wire.SECONDARY_HEADER_FLAG > 0) & (crc == stored))
    cols = {
        "start": starts[ok], "end": ends[ok], "apid": (word & wire.APID_MASK)[ok],
        "seq": (seq & wire.SEQ_COUNT_MASK)[ok], "flags": (seq >> wire.SEQ_FLAGS_SHIFT)[ok],
        "time_s": h["coarse"][ok] + h["fine"][ok] / wire.FINE_PER_S,
        "version": h["version"][ok].astype(np.int64), "layout_id": h["layout_id"][ok].astype(np.int64),
        "run_id": h["run_id"][ok].astype(np.int64), "src": np.array(idx, np.int64)[ok],
        "offset": np.zeros(int(ok.sum()), np.int64),
    }
    split: list[tuple[int, Packet]] = []
    rest = np.ones(len(sources), bool)
    rest[cols["src"]] = False
    for j in np.flatnonzero(rest).tolist():  # in input order
        name, data = sources[j]
        if isinstance(data, Exception):
            damaged.append(Damaged(name, 0, 0, None, None, f"unreadable: {data}"))
            continue
        got, bad = split_packets(name, data)
        split += [(j, p) for p in got]
        damaged += bad
    if split:  # their bytes go after the whole files' (a copy of the buffer: damaged input only)
        extra = [p.raw for _, p in split]
        more = np.fromiter(map(len, extra), np.int64, len(extra))
        at = len(joined) + np.concatenate(([0], np.cumsum(more)[:-1])).astype(np.int64)
        joined += b"".join(extra)
        buf = np.frombuffer(joined, np.uint8)
        add = {"start": at, "end": at + more, "apid": [p.apid for _, p in split], "seq": [p.seq for _, p in split],
               "flags": [p.seq_flags for _, p in split], "time_s": [p.time_s for _, p in split],
               "version": [p.version for _, p in split], "layout_id": [p.layout_id for _, p in split],
               "run_id": [p.run_id for _, p in split], "src": [j for j, _ in split],
               "offset": [p.offset for _, p in split]}
        cols = {k: np.concatenate([v, np.asarray(add[k], v.dtype)]) for k, v in cols.items()}
        order = np.lexsort((cols["offset"], cols["src"]))  # input order: by source, then offset
        cols = {k: v[order] for k, v in cols.items()}
    return PacketTable(joined, buf, names=[n for n, _ in sources], **cols), damaged


def unique(table: PacketTable, rows: np.ndarray) -> tuple[np.ndarray, int]:
    """``rows`` without duplicates (the first of each is kept), and how many were dropped.

    A duplicate is the same bytes on the same APID and count: keyed on (apid, seq) as arrays,
    the bytes compared only where that pair repeats (hashing every packet's bytes costs more).
    """
    key = table.apid[rows] << 14 | table.seq[rows]
    ks = np.sort(key)
    repeated = np.unique(ks[1:][ks[1:] == ks[:-1]])
    if not len(repeated):
        return rows, 0
    drop = np.zeros(len(rows), bool)
    seen: dict[int, list[bytes]] = {}
    for k in np.flatnonzero(np.isin(key, repeated)).tolist():  # in input order
        j = int(rows[k])
        raw = table.buf[int(table.start[j]) : int(table.end[j])]
        same = seen.setdefault(int(key[k]), [])
        if raw in same:
            drop[k] = True
        else:
            same.append(raw)
    return rows[~drop], int(drop.sum())


def run_of(name: str) -> str:
    """The directory a packet file is in (a damaged packet's run is a run of its directory:
    its run id, in the header the CRC failed on, is not trusted)."""
    return str(Path(name).parent)


def sequence_gaps(table: PacketTable, rows: np.ndarray, known: dict, run: int = 0) -> list[Gap]:
    names = {}
    for L in known.values():
        names.update({s.apid: f"tier {s.tier}" for s in L.streams})
        names[L.events_apid], names[L.meta_apid] = "events", "meta"
    apid, seq, t = table.apid[rows], table.seq[rows], table.time_s[rows]
    order = np.lexsort((seq, t, apid))  # per APID by time, then seq (stable)
    apid, seq, t = apid[order], seq[order], t[order]
    jump = np.flatnonzero((apid[1:] == apid[:-1]) & ((seq[1:] - seq[:-1]) % wire.SEQ_MODULO > 1))
    return [Gap(int(apid[j]), names.get(int(apid[j]), "?"), int(seq[j]), int(seq[j + 1]),
                int((seq[j + 1] - seq[j]) % wire.SEQ_MODULO) - 1, float(t[j]), float(t[j + 1]), run) for j in jump]
