"""The onboard downlink encoder: decision and event records -> CCSDS packets in the outbox.

Records accumulate in a *window* (one pass: ``pass_interval_s`` of record time). At the window's
end (or :meth:`Encoder.flush`) every tier is encoded column-wise; if the packets exceed
``byte_budget_per_pass``, the lowest tier keeps only every k-th record, k growing until the
window fits or the tier is down to one record, before the next tier up is touched. Each packet
carries its tier's k and the window's first cycle and size, so the ground can list what was
thinned. Events are never thinned.

Packets are written to the outbox one per file, ``<counter>_<apid>_<seq>.pkt``, under a
temporary name and then renamed. The sequence count of each APID and the file counter live in
``.downlink-state.json`` (written before the packets it reserves counts for), so a restart
continues them: a crash can leave a gap, never a reused count.
"""

from __future__ import annotations

import json
import math
import os
import struct
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zstandard
from spacepackets.ccsds.spacepacket import SequenceFlags

from flight_bundle.downlink import wire
from schemas.errors import PacketError
from schemas.packet import PacketConfig, PacketLayout, StreamLayout

STATE_FILE = ".downlink-state.json"
MAX_PROBLEM_CHARS = 240
MAX_PROBLEMS = 16


@dataclass
class _Stream:
    layout: StreamLayout
    getters: list[tuple[str, str, dict | None]]
    steps: np.ndarray
    time_col: int | None
    bytes_per_record: float = 0.0
    rows: list[list[Any]] = field(default_factory=list)

    @property
    def has_problems(self) -> bool:
        """The stream holding ``time_s`` (tier 0) also carries the translator's problems."""
        return self.time_col is not None
    rows: list[list[Any]] = field(default_factory=list)


@dataclass
class WindowReport:
    """What one flush sent: packets and bytes per APID, the thinning, and the budget."""

    records: int
    packets: int
    bytes: int
    budget: int
    thin_k: dict[int, int]
    over_budget: bool


class Encoder:
    """Encode decision and event records into packets in ``outbox``.

    Args:
        config: Resolved downlink settings (sizes, budget, window, zstd level).
        outbox: Directory the packets go to (created if missing).
        layout: Field layout (:func:`schemas.packet.build_layout`).
        dictionary: zstd dictionary bytes; its id must match ``layout.dictionary_id``.
        fsync: fsync each packet file before its rename (off only for benchmarks and tests).

    Raises:
        PacketError: the dictionary does not match the layout, or the state file is damaged.
    """

    def __init__(
        self,
        config: PacketConfig,
        outbox: Path,
        layout: PacketLayout,
        dictionary: bytes | None = None,
        fsync: bool = True,
    ):
        self.config = config
        self.layout = layout
        self.layout_id = layout.layout_id
        self.outbox = Path(outbox)
        self.outbox.mkdir(parents=True, exist_ok=True)
        self.fsync = fsync
        self.reports: list[WindowReport] = []
        self.collect_bodies: list[bytes] | None = None  # set to a list to sample payloads
        self._dict = None
        if dictionary and config.use_dictionary:
            self._dict = zstandard.ZstdCompressionDict(dictionary)
            if self._dict.dict_id() != layout.dictionary_id:
                raise PacketError(
                    f"downlink encoder: dictionary id {self._dict.dict_id()} does not match the "
                    f"layout's dictionary_id {layout.dictionary_id}; rebuild the layout with it"
                )
        elif layout.dictionary_id:
            raise PacketError(
                "downlink encoder: the layout names a zstd dictionary "
                f"(id {layout.dictionary_id}) but none was given (or use_dictionary is off)"
            )
        self._plain = zstandard.ZstdCompressor(
            level=config.zstd_level, write_checksum=False, write_dict_id=False
        )
        self._zc = (
            zstandard.ZstdCompressor(
                level=config.zstd_level, dict_data=self._dict, write_checksum=False,
                write_dict_id=False,
            )
            if self._dict is not None
            else self._plain
        )
        self._streams = [self._compile(s) for s in layout.streams]
        self._events: list[dict[str, Any]] = []
        self._window_start: float | None = None
        self._first_cycle: int | None = None
        self._last_time = 0.0
        self._pending_bytes = 0
        self._state = self._load_state()
        self._announce(dictionary if self._dict is not None else None)

    # -- public API -----------------------------------------------------------------------

    def add_decision(self, record: Mapping[str, Any]) -> None:
        """Queue one decision record; flushes first if it starts a new pass window."""
        t = record.get("time_s")
        t = float(t) if isinstance(t, int | float) and math.isfinite(t) else self._last_time
        self._roll_window(t)
        self._last_time = t
        if self._first_cycle is None:
            c = record.get("cycle")
            self._first_cycle = int(c) if isinstance(c, int) else 0
        probs = record.get("probs") or {}
        obs = record.get("observation") or {}
        tlm = record.get("telemetry") or {}
        for s in self._streams:
            row = []
            for where, key, enum in s.getters:
                if where == "r":
                    v = record.get(key)
                    if enum is not None:
                        if key == "action_index" and v is None and record.get("action"):
                            v = record.get("action")
                        v = enum.get(v)
                elif where == "p":
                    v = probs.get(key)
                elif where == "o":
                    v = obs.get(key)
                else:
                    v = tlm.get(key)
                row.append(v)
            if s.has_problems:
                row.append(_problems(record.get("problems")))
            s.rows.append(row)
        if len(self._streams[0].rows) >= 0xFFFF:
            self.flush()

    def add_event(self, event: Mapping[str, Any]) -> None:
        """Queue one event record ``{"time_s", "kind", "detail"}``; events are never thinned."""
        self._events.append(dict(event))

    def flush(self) -> WindowReport | None:
        """Encode and write the current window; returns what was sent (None if empty)."""
        n = len(self._streams[0].rows)
        if n == 0 and not self._events:
            return None
        budget = self.config.byte_budget_per_pass
        events = self._event_packets()
        thin = {s.layout.apid: 1 for s in self._streams}
        packets = {s.layout.apid: self._tier_packets(s, 1) for s in self._streams}

        def total() -> int:
            tiers = sum(len(u) for ps in packets.values() for _, u in ps)
            evs = sum(len(u) for _, u in events)
            count = len(events) + sum(len(ps) for ps in packets.values())
            return tiers + evs + count * wire.OVERHEAD + self._pending_bytes

        for s in reversed(self._streams):  # lowest priority (highest tier number) first
            apid = s.layout.apid
            while total() > budget and thin[apid] < n:
                size = sum(len(u) + wire.OVERHEAD for _, u in packets[apid])
                want = size - (total() - budget)
                k = thin[apid]
                guess = math.ceil(k * size / want) if want > 0 else n
                thin[apid] = min(n, max(k + 1, guess))
                packets[apid] = self._tier_packets(s, thin[apid])
            if total() <= budget:
                break
        spent = total()
        ordered = [(self.layout.events_apid, t, u) for t, u in events] + [
            (apid, t, u) for apid, ps in packets.items() for t, u in ps
        ]
        self._write(ordered)
        report = WindowReport(
            records=n, packets=len(ordered), bytes=spent, budget=budget, thin_k=thin,
            over_budget=spent > budget,
        )
        self.reports.append(report)
        for s in self._streams:
            s.rows.clear()
        self._events.clear()
        self._first_cycle = None
        self._pending_bytes = 0
        return report

    def close(self) -> None:
        """Flush what is queued (call at shutdown)."""
        self.flush()

    # Sink protocol of the serve loop (flight_bundle.outbox.Sink).
    def decision(self, record: Mapping[str, Any]) -> None:
        self.add_decision(record)

    def event(self, record: Mapping[str, Any]) -> None:
        self.add_event(record)

    @property
    def sequence_counts(self) -> dict[int, int]:
        """Next sequence count per APID (already wrapped to 14 bits)."""
        return {int(k): v % wire.SEQ_MODULO for k, v in self._state["seq"].items()}

    # -- internals ------------------------------------------------------------------------

    def _compile(self, stream: StreamLayout) -> _Stream:
        getters: list[tuple[str, str, dict | None]] = []
        for f in stream.fields:
            where, _, sub = f.key.partition("/")
            enum = None
            if f.kind == "enum":
                enum = {c: float(i) for i, c in enumerate(f.choices)}
                if f.key == "action_index":  # the record gives an index; codes are index + 1
                    enum = {i - 1: float(i) for i in range(1, len(f.choices))}
                    enum.update({c: float(i) for i, c in enumerate(f.choices) if c is not None})
                    enum[None] = 0.0
            if sub:
                getters.append(({"probs": "p", "observation": "o"}.get(where, "t"), sub, None))
            else:
                getters.append(("r", where, enum))
        steps = np.array([f.step for f in stream.fields], dtype=np.float64)
        keys = [f.key for f in stream.fields]
        time_col = keys.index("time_s") if "time_s" in keys else None
        return _Stream(layout=stream, getters=getters, steps=steps, time_col=time_col)

    def _roll_window(self, t: float) -> None:
        period = self.config.pass_interval_s
        if self._window_start is None:
            self._window_start = math.floor(t / period) * period
        elif t >= self._window_start + period or t < self._window_start:
            self.flush()
            self._window_start = math.floor(t / period) * period

    def _matrix(self, s: _Stream) -> tuple[np.ndarray, np.ndarray | None, list]:
        width = len(s.layout.fields)
        rows = [r[:width] for r in s.rows] if s.has_problems else s.rows
        try:
            values = np.array(rows, dtype=np.float64)
        except (TypeError, ValueError):
            values = np.array([[_to_float(v) for v in r] for r in rows], dtype=np.float64)
        present = None
        if np.isnan(values).any():
            present = np.array([[_to_float(v) is not None for v in r] for r in rows])
        problems = [r[width] for r in s.rows] if s.has_problems else []
        return values, present, problems

    def _tier_packets(self, s: _Stream, k: int) -> list[tuple[float, bytes]]:
        values, present, problems = self._matrix(s)
        ints, specials = wire.quantise(values, s.steps, present)
        idx = np.arange(0, len(ints), k)
        header = (self._first_cycle or 0) & 0xFFFFFFFF, len(ints)
        out: list[tuple[float, bytes]] = []
        limit = self.config.max_packet_bytes - wire.OVERHEAD
        start = 0
        guess = max(1, int(limit / s.bytes_per_record)) if s.bytes_per_record else len(idx)
        by_row: dict[int, list] = {}
        for r, c, code, v in specials:
            by_row.setdefault(r, []).append((c, code, v))
        times = values[:, s.time_col] if s.time_col is not None else None
        while start < len(idx):
            n = min(guess, len(idx) - start, 0xFFFF)
            while True:
                sel = idx[start : start + n]
                ud = self._tier_user_data(ints[sel], sel, by_row, problems, k, header)
                if len(ud) <= limit or n == 1:
                    break
                n = max(1, min(n - 1, int(n * limit / len(ud) * 0.97)))
            if len(ud) > limit:
                raise PacketError(
                    f"downlink encoder: one record of tier {s.layout.tier} needs {len(ud)} B, more "
                    f"than max_packet_bytes {self.config.max_packet_bytes} minus "
                    f"{wire.OVERHEAD} B of headers; raise max_packet_bytes"
                )
            t0 = float(times[sel[0]]) if times is not None else self._window_start or 0.0
            out.append((t0, ud))
            start += n
            if n > 4:  # learn the packing from full packets; short tails say little
                s.bytes_per_record = len(ud) / n / 0.97
            guess = n
        return out

    def _tier_user_data(self, ints, sel, by_row, problems, k, header) -> bytes:
        specials = []
        if by_row:
            for j, r in enumerate(sel):
                for c, code, v in by_row.get(int(r), ()):
                    specials.append((j, c, code, v))
        strings = [(j, problems[r]) for j, r in enumerate(sel) if problems and problems[r]]
        body = wire.encode_body(ints, specials, strings)
        if self.collect_bodies is not None:
            self.collect_bodies.append(body)
        flags = wire.FLAG_DICT if self._dict is not None else 0
        return wire.TIER_HEADER.pack(flags, min(k, 0xFFFF), header[0], header[1]) + self._zc.compress(
            body
        )

    def _event_packets(self) -> list[tuple[float, bytes]]:
        out: list[tuple[float, bytes]] = []
        limit = self.config.max_packet_bytes - wire.OVERHEAD - 1
        lines = [_event_line(e, limit) for e in self._events]
        start = 0
        while start < len(lines):
            n = len(lines) - start
            while True:
                data = self._plain.compress("\n".join(lines[start : start + n]).encode())
                if len(data) <= limit or n == 1:
                    break
                n = max(1, min(n - 1, int(n * limit / len(data) * 0.97)))
            t = self._events[start].get("time_s")
            out.append((float(t) if isinstance(t, int | float) else self._last_time, b"\0" + data))
            start += n
        return out

    def _announce(self, dictionary: bytes | None) -> None:
        """Meta packets: the layout and the dictionary, so the ground needs nothing else."""
        text = self.layout.canonical_json().encode()
        blob = struct.pack(">I", len(text)) + text + (dictionary or b"")
        data = self._plain.compress(blob)
        size = self.config.max_packet_bytes - wire.OVERHEAD
        chunks = [data[i : i + size] for i in range(0, len(data), size)]
        packets = [(self.layout.meta_apid, self._last_time, c) for c in chunks]
        self._write(packets, segmented=True)
        self._pending_bytes += sum(len(c) + wire.OVERHEAD for c in chunks)

    def _load_state(self) -> dict[str, Any]:
        path = self.outbox / STATE_FILE
        if not path.exists():
            return {"seq": {}, "files": 0}
        try:
            state = json.loads(path.read_text())
            state["seq"] = {str(k): int(v) for k, v in state["seq"].items()}
            state["files"] = int(state["files"])
            return state
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
            raise PacketError(
                f"{path}: downlink state is damaged ({exc}); move it away to restart the "
                "sequence counts at 0 (the ground will report a gap)"
            ) from exc

    def _save_state(self) -> None:
        path = self.outbox / STATE_FILE
        tmp = path.with_name(f".tmp-{path.name}")
        tmp.write_text(json.dumps(self._state, sort_keys=True))
        os.replace(tmp, path)

    def _write(self, packets: Sequence[tuple[int, float, bytes]], segmented: bool = False) -> None:
        first = {}
        for apid, _, _ in packets:
            key = str(apid)
            first.setdefault(key, self._state["seq"].get(key, 0))
            self._state["seq"][key] = self._state["seq"].get(key, 0) + 1
        file_no = self._state["files"]
        self._state["files"] = file_no + len(packets)
        self._save_state()  # reserve the counts before any packet exists
        seqs = dict(first)
        for i, (apid, t, ud) in enumerate(packets):
            key = str(apid)
            seq = seqs[key]
            seqs[key] = seq + 1
            flags = SequenceFlags.UNSEGMENTED
            if segmented and len(packets) > 1:
                flags = (
                    SequenceFlags.FIRST_SEGMENT if i == 0
                    else SequenceFlags.LAST_SEGMENT if i == len(packets) - 1
                    else SequenceFlags.CONTINUATION_SEGMENT
                )
            data = wire.frame(apid, seq, t, self.layout_id, ud, flags)
            name = f"{file_no + i:09d}_{apid:03x}_{seq % wire.SEQ_MODULO:05d}.pkt"
            tmp = self.outbox / f".tmp-{name}"
            with tmp.open("wb") as fh:
                fh.write(data)
                if self.fsync:
                    fh.flush()
                    os.fsync(fh.fileno())
            os.replace(tmp, self.outbox / name)


def _to_float(v: Any) -> float | None:
    """A cell as float, None when it is missing or not a number."""
    if v is None:
        return None
    try:
        return float(v)
    except (TypeError, ValueError):
        return None


def _problems(problems: Any) -> list[str]:
    if not problems:
        return []
    if isinstance(problems, str):
        problems = [problems]
    out = []
    for p in list(problems)[:MAX_PROBLEMS]:
        text = str(p)
        if len(text) > MAX_PROBLEM_CHARS:
            text = text[:MAX_PROBLEM_CHARS] + f"...(+{len(text) - MAX_PROBLEM_CHARS} chars)"
        out.append(text)
    if len(problems) > MAX_PROBLEMS:
        out.append(f"...(+{len(problems) - MAX_PROBLEMS} more problems)")
    return out


def _event_line(event: Mapping[str, Any], limit: int) -> str:
    text = original = json.dumps(event, separators=(",", ":"), default=str, allow_nan=True)
    room = limit - 64  # incompressible text must still fit one packet after zstd framing
    if len(text.encode()) > room:  # keep one event within one packet, and say it was cut
        head = {"time_s": event.get("time_s"), "kind": str(event.get("kind"))[:32]}
        cut = room - len(json.dumps({**head, "detail": {"truncated": ""}})) - 16
        text = json.dumps(
            {**head, "detail": {"truncated": original.encode()[: max(cut, 0)].decode("utf-8", "ignore")}},
            separators=(",", ":"), default=str,
        )
        while len(text.encode()) > room:  # escapes can lengthen the JSON; shrink until it fits
            cut -= 32
            text = json.dumps(
                {**head, "detail": {"truncated": original.encode()[: max(cut, 0)].decode("utf-8", "ignore")}},
                separators=(",", ":"), default=str,
            )
    return text
