"""The onboard downlink encoder: decision and event records -> CCSDS packets in the outbox.

Records accumulate in a *window* (one pass: ``pass_interval_s`` of record time), one flat row of
values each. At the window's end (or :meth:`Encoder.flush`) the rows become each tier's column
buffer and :class:`flight_bundle.downlink.window.Window` encodes them within the pass's byte
budget. Events are never thinned.

Packets are written to the outbox one per file, ``<counter>_<apid>_<seq>.pkt``, under a
temporary name and then renamed. The sequence count of each APID and the file counter live in
two state slots written in turn (:mod:`flight_bundle.downlink.slots`; saved before the packets
they reserve counts for), so a restart continues them: a crash can leave a gap, never a reused
count.
"""

from __future__ import annotations

import json
import math
import operator
import os
import re
import secrets
import struct
from collections.abc import Hashable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zstandard
from spacepackets.ccsds.spacepacket import SequenceFlags

import flight_bundle.downlink.codec as codec
import flight_bundle.downlink.wire as wire
from flight_bundle.downlink.derive import Deriver
from flight_bundle.downlink.journal import JOURNAL_FILE, Journal, read_journal
from flight_bundle.downlink.slots import StateSlots
from flight_bundle.downlink.window import Stream, Window
from schemas.packet import PacketConfig, PacketLayout, StreamLayout

MAX_PROBLEM_CHARS = 240
MAX_PROBLEMS = 16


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
        fsync: fsync each packet file before its rename, and each state save before the
            packets it reserves for (off only for benchmarks and tests).
        run_id: The run id of a new outbox (None: drawn at random); an outbox whose state
            has one keeps it. Every packet carries it, so the ground tells runs apart even
            when their packets arrive in one stream.

    Raises:
        PacketError: every state slot is damaged.
    """

    def __init__(
        self,
        config: PacketConfig,
        outbox: Path,
        layout: PacketLayout,
        fsync: bool = True,
        run_id: int | None = None,
    ):
        self.config = config
        self.layout = layout
        self.layout_id = layout.layout_id
        self.outbox = Path(outbox)
        self.outbox.mkdir(parents=True, exist_ok=True)
        self.fsync = fsync
        self.reports: list[WindowReport] = []
        # set to a list to keep what each body was made of: (apid, ints, specials, strings,
        # predictor choice, head base), the arguments of codec.encode_body (code training)
        self.collect_inputs: list[tuple] | None = None
        self._plain = zstandard.ZstdCompressor(  # events and meta
            level=config.zstd_level, write_checksum=False, write_dict_id=False
        )
        self._zc = zstandard.ZstdCompressor(compression_params=wire.tier_compression(config.zstd_level))
        self._streams = [self._compile(s) for s in layout.streams]
        self._compile_flat()
        self._deriver: Deriver | None = None
        self._obs_index: dict[str, int] = {}
        self._tlm_names = [name for s in self._streams for _, name in s.tlm]
        if layout.translator is not None and layout.observation is not None and any(
            len(s.residual_cols) for s in self._streams
        ):
            self._deriver = Deriver(layout.translator, layout.observation, self._tlm_names)
            self._obs_index = {n: i for i, n in enumerate(layout.observation.names)}
        self._events: list[dict[str, Any]] = []
        self._window_start: float | None = None
        self._first_cycle: int | None = None
        # Downlinked cycle numbers continue across restarts (the runtime's count restarts at 0),
        # so the ground's de-duplication on cycle never mistakes a new record for a re-sent one.
        self._cycle_offset: int | None = None
        self._next_cycle = 0
        self._last_time = 0.0
        self._decided = False  # a decision was queued: _last_time is mission time
        self._pending_bytes = 0
        self._slots = StateSlots(self.outbox, fsync)
        self._state = _past_outbox(self._slots.load(), self.outbox)
        if not isinstance(self._state.get("run"), int):  # a new outbox (or its state was lost)
            self._state["run"] = secrets.randbits(32) if run_id is None else run_id & 0xFFFFFFFF
        self.run_id: int = self._state["run"]
        for note in self._slots.notes:  # a damaged slot: resumed from the other, and said so
            self.add_event({"time_s": None, "kind": "downlink_state", "detail": note})
        self._announce()
        self._journal = Journal(self.outbox, self.layout_id, self._flat_width)
        self._journal_note: str | None = None
        self._recover(read_journal(self.outbox / JOURNAL_FILE))

    # -- public API -----------------------------------------------------------------------

    def add_decision(self, record: Mapping[str, Any]) -> None:
        """Queue one decision record; flushes first if it starts a new pass window.

        The per-record work is one flat row of the record's values (a list built by C
        calls: itemgetters over its dicts); the flush converts the window's rows to one float
        matrix, and quantising, predicting and compressing happen once per packet.
        """
        t = record.get("time_s")
        t = float(t) if isinstance(t, int | float) and math.isfinite(t) else self._last_time
        self._roll_window(t)
        self._last_time = t
        if not self._decided:
            self._decided = True
            for e in self._events:  # queued before any decision: the first decision's time
                if e.get("time_s") is None:
                    e["time_s"] = t
        c = record.get("cycle")
        if isinstance(c, int) and not isinstance(c, bool):
            if self._cycle_offset is None:
                self._cycle_offset = max(0, int(self._state.get("next_cycle", 0)) - c)
            self._next_cycle = max(self._next_cycle, c + self._cycle_offset + 1)
            c += self._cycle_offset
        if self._first_cycle is None:
            self._first_cycle = c if isinstance(c, int) and not isinstance(c, bool) else 0
        get = record.get
        probs = get("probs") or {}
        obs = get("observation") or {}
        tlm = get("telemetry") or {}
        try:  # the usual record: every key present, every enum known (C calls, no per-cell Python)
            row = [c if key == "cycle" else get(key) if enum is None else enum[
                get("action") if act and get(key) is None and get("action") else get(key)]
                for key, enum, act in self._scalar_keys]
            row += self._get_probs(probs)
            row += self._get_obs(obs)
            row += self._get_tlm(tlm)
            if None in row:
                raise KeyError(None)
        except (KeyError, TypeError, ValueError):
            row = self._slow_row(record, c, probs, obs, tlm)
        problems = _problems(get("problems"))
        self._journal.append(row, problems)
        if self._journal.failed is not None:
            self._journal_failed()
        self._rows.append(row)
        self._problems.append(problems)
        if len(self._rows) >= 0xFFFF:
            self.flush()

    def _slow_row(self, record: Mapping[str, Any], cycle: Any, *sources: Any) -> list:
        """One flat row cell by cell: a missing key, None or unknown enum value is MISS."""
        row = []
        for key, enum, act in self._scalar_keys:
            v = cycle if key == "cycle" else record.get(key)
            if enum is not None:
                if act and v is None and record.get("action"):
                    v = record.get("action")
                v = enum.get(v) if isinstance(v, Hashable) else None
            row.append(_cell(v))
        for keys, d in zip(self._source_keys, sources, strict=True):
            get = d.get if isinstance(d, Mapping) else (lambda k: None)
            row += [codec.MISS if (v := get(k)) is None else v for k in keys]
        return row

    def _materialise(self) -> None:
        """The window's flat rows -> each stream's column buffer (one numpy conversion)."""
        rows = self._rows
        try:
            flat = np.array(rows, dtype=np.float64)
        except (TypeError, ValueError, OverflowError):  # a text or an object: row by row
            flat = np.array([_floats(r) for r in rows], dtype=np.float64)
        flat = flat.reshape(len(rows), self._flat_width)
        for s in self._streams:
            s.buf = flat[:, s.flat]
            if s.basis_col is not None:
                s.buf[:, s.basis_col] = 0.0
            s.n = len(rows)
            s.problems = list(self._problems) if s.has_problems else []

    def add_event(self, event: Mapping[str, Any], restamp: bool = True) -> None:
        """Queue one event record ``{"time_s", "kind", "detail"}``; events are never thinned.

        The downlink has one time base, the decisions' (mission time): the event's own
        ``time_s`` (the sender's clock) is kept as ``clock_s`` and ``time_s`` becomes the time
        of the last decision queued before it (of the window's first one when none was).
        """
        event = dict(event)
        if restamp:
            event["clock_s"] = event.get("time_s")
            event["time_s"] = self._last_time if self._decided else None
        journal = getattr(self, "_journal", None)  # None while __init__ announces
        if journal is not None:
            journal.append_event(event)
        self._events.append(event)

    def flush(self) -> WindowReport | None:
        """Encode and write the current window; returns what was sent (None if empty)."""
        self._materialise()
        n = self._streams[0].n
        if n == 0 and not self._events:
            return None
        budget = self.config.byte_budget_per_pass
        events = self._event_packets()
        window = Window(self.config, self._streams, self._deriver, self._obs_index, self._first_cycle,
                        self._window_start, self._zc, self.collect_inputs)
        fixed = sum(len(u) + wire.OVERHEAD for _, u in events) + self._pending_bytes
        packets, thin, spent = window.encode(fixed)
        if self._next_cycle:
            self._state["next_cycle"] = self._next_cycle  # saved with the counts below
        ordered = [(self.layout.events_apid, t, u) for t, u in events] + [
            (apid, t, u) for apid, ps in packets.items() for t, u in ps
        ]
        self._write(ordered)
        self._journal.clear()  # the window's rows are packets now
        report = WindowReport(
            records=n, packets=len(ordered), bytes=spent, budget=budget, thin_k=thin,
            over_budget=spent > budget,
        )
        self.reports.append(report)
        for s in self._streams:
            s.n = 0
            s.problems = []
        self._rows, self._problems = [], []
        self._events.clear()
        self._first_cycle = None
        self._pending_bytes = 0
        return report

    def close(self) -> None:
        """Flush what is queued, remove the write-ahead and close the state slots (call at
        shutdown)."""
        self.flush()
        self._journal.close(remove=True)
        self._slots.close()

    def _journal_failed(self) -> None:
        """Say once per failure spell that the open window is held in memory only."""
        why = self._journal.failed
        if why != self._journal_note:
            self._journal_note = why
            self._events.append({"time_s": self._last_time if self._decided else None, "clock_s": None,
                                 "kind": "downlink_state",
                                 "detail": f"write-ahead failed ({why}): the open window is held in "
                                           "memory only until the next flush"})

    def _recover(self, old: Any) -> None:
        """Start the write-ahead; a journal left by a crash is sent first, as a window of its own.

        Its rows are written to the new journal before that window is flushed, so a crash
        during the recovery loses nothing either. A journal of another layout (the bundle
        changed) cannot be re-encoded: its rows are reported lost.
        """
        self._journal.open()
        pending = list(self._events)  # queued before the journal existed (a damaged slot)
        for e in pending:
            self._journal.append_event(e)
        if old is None or (not old.rows and not old.events and not old.torn_bytes and old.note is None):
            return
        for e in old.events:
            self.add_event(e, restamp=False)
        detail: dict[str, Any] = {"rows_recovered": 0, "torn_bytes": old.torn_bytes,
                                  "rows_lost": 1 if old.torn_bytes else 0, "cause": "crash"}
        if old.note is not None or old.layout_id != self.layout_id or old.width != self._flat_width:
            detail.update(rows_lost=len(old.rows) + detail["rows_lost"], reason=old.note or (
                f"write-ahead of layout 0x{(old.layout_id or 0):08x} width {old.width}, this "
                f"encoder's is 0x{self.layout_id:08x} width {self._flat_width}: not re-encoded"))
            self.add_event({"time_s": None, "kind": "downlink_recovered", "detail": detail})
            return
        cyc = [k for k, _, _ in self._scalar_keys].index("cycle")
        tim = [k for k, _, _ in self._scalar_keys].index("time_s") if any(
            k == "time_s" for k, _, _ in self._scalar_keys) else None
        for row, problems in zip(old.rows, old.problems, strict=True):
            t = row[tim] if tim is not None else self._last_time
            if math.isfinite(t):
                self._roll_window(t)
                self._last_time = t
            if math.isfinite(row[cyc]):
                c = int(row[cyc])
                self._next_cycle = max(self._next_cycle, c + 1)
                if self._first_cycle is None:
                    self._first_cycle = c
            self._journal.append(row, problems)
            self._rows.append(row)
            self._problems.append(problems)
        detail["rows_recovered"] = len(old.rows)
        detail["events_recovered"] = len(old.events)
        self.add_event({"time_s": self._last_time if old.rows else None, "kind": "downlink_recovered",
                        "detail": detail})
        self.flush()
        if self._next_cycle:  # the new run's cycles continue after the recovered ones
            self._state["next_cycle"] = max(int(self._state.get("next_cycle", 0)), self._next_cycle)

    # Sink protocol of the serve loop (flight_bundle.sink.Sink).
    def decision(self, record: Mapping[str, Any]) -> None:
        self.add_decision(record)

    def event(self, record: Mapping[str, Any]) -> None:
        self.add_event(record)

    @property
    def sequence_counts(self) -> dict[int, int]:
        """Next sequence count per APID (already wrapped to 14 bits)."""
        return {int(k): v % wire.SEQ_MODULO for k, v in self._state["seq"].items()}

    # -- internals ------------------------------------------------------------------------

    def _compile(self, stream: StreamLayout) -> Stream:
        s = Stream(stream, np.array([f.step for f in stream.fields], dtype=np.float64))
        seg: list[tuple[int, str, str]] = []
        for i, f in enumerate(stream.fields):
            where, _, sub = f.key.partition("/")
            if f.key == "basis":
                s.basis_col = i
                continue
            if sub:
                seg.append((i, where, sub))
                if where == "telemetry":
                    s.tlm.append((i, sub))
                continue
            enum = None
            if f.kind == "enum":
                enum = {c: float(j) for j, c in enumerate(f.choices)}
                if f.key == "action_index":  # the record gives an index; codes are index + 1
                    enum = {j - 1: float(j) for j in range(1, len(f.choices))}
                    enum.update({c: float(j) for j, c in enumerate(f.choices) if c is not None})
                    enum[None] = 0.0
            s.scalars.append((i, where, enum))
        # contiguous runs of one source become one slice assignment per record
        j = 0
        while j < len(seg):
            k = j
            while k + 1 < len(seg) and seg[k + 1][0] == seg[k][0] + 1 and seg[k + 1][1] == seg[j][1]:
                k += 1
            keys = tuple(x[2] for x in seg[j : k + 1])
            getter = operator.itemgetter(*keys) if len(keys) > 1 else (lambda d, k=keys[0]: (d[k],))
            s.segments.append((seg[j][0], seg[k][0] + 1, seg[j][1], keys, getter))
            j = k + 1
        return s

    def _compile_flat(self) -> None:
        """One flat row per record for every stream: the scalars, then each source's keys.

        ``add_decision`` builds that row with a few C calls (itemgetters over the record's
        dicts); the flush turns the window's rows into one float matrix and gives each stream
        its columns (``Stream.flat``) of it.
        """
        scalars: list[tuple[str, dict | None, bool]] = []
        by_source: dict[str, list[str]] = {src: [] for src in _SOURCES}
        for s in self._streams:
            for _, key, enum in s.scalars:
                if key not in [k for k, _, _ in scalars]:
                    scalars.append((key, enum, key == "action_index"))
            for _, _, src, keys, _ in s.segments:
                by_source[src] += [k for k in keys if k not in by_source[src]]
        if "cycle" not in [k for k, _, _ in scalars]:
            scalars.insert(0, ("cycle", None, False))
        self._scalar_keys = scalars
        self._source_keys = [tuple(by_source[src]) for src in _SOURCES]
        self._get_probs, self._get_obs, self._get_tlm = (_getter(k) for k in self._source_keys)
        pos = {k: i for i, (k, _, _) in enumerate(scalars)}
        for src, keys in zip(_SOURCES, self._source_keys, strict=True):
            pos.update({f"{src}/{k}": len(pos) + i for i, k in enumerate(keys)})
        self._flat_width = len(pos)
        for s in self._streams:
            s.flat = np.array([pos.get(f.key, 0) for f in s.layout.fields], dtype=np.int64)
        self._rows: list[list] = []
        self._problems: list[list[str]] = []

    def _roll_window(self, t: float) -> None:
        period = self.config.pass_interval_s
        if self._window_start is None:
            self._window_start = math.floor(t / period) * period
        elif t >= self._window_start + period or t < self._window_start:
            self.flush()
            self._window_start = math.floor(t / period) * period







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

    def _announce(self) -> None:
        """Meta packets: the layout."""
        text = self.layout.canonical_json().encode()
        blob = struct.pack(">I", len(text)) + text
        data = self._plain.compress(blob)
        size = self.config.max_packet_bytes - wire.OVERHEAD
        chunks = [data[i : i + size] for i in range(0, len(data), size)]
        packets = [(self.layout.meta_apid, self._last_time, c) for c in chunks]
        self._write(packets, segmented=True)
        self._pending_bytes += sum(len(c) + wire.OVERHEAD for c in chunks)

    def _write(self, packets: Sequence[tuple[int, float, bytes]], segmented: bool = False) -> None:
        first = {}
        for apid, _, _ in packets:
            key = str(apid)
            first.setdefault(key, self._state["seq"].get(key, 0))
            self._state["seq"][key] = self._state["seq"].get(key, 0) + 1
        file_no = self._state["files"]
        self._state["files"] = file_no + len(packets)
        self._slots.save(self._state)  # reserve the counts before any packet exists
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
            data = wire.frame(apid, seq, t, self.layout_id, ud, flags, run_id=self.run_id)
            name = _packet_name(file_no + i, apid, seq)
            tmp = self.outbox / f".tmp-{name}"
            with tmp.open("wb") as fh:
                fh.write(data)
                if self.fsync:
                    fh.flush()
                    os.fsync(fh.fileno())
            os.replace(tmp, self.outbox / name)


_SOURCES = ("probs", "observation", "telemetry")
_PACKET_NAME = re.compile(r"(\d{9,})_([0-9a-f]{3})_(\d{5})\.pkt")  # what _packet_name writes


def _packet_name(file_no: int, apid: int, seq: int) -> str:
    """An outbox file's name: ``<counter>_<apid>_<seq>.pkt`` (:data:`_PACKET_NAME` reads it)."""
    return f"{file_no:09d}_{apid:03x}_{seq % wire.SEQ_MODULO:05d}.pkt"


def _past_outbox(state: dict[str, Any], outbox: Path) -> dict[str, Any]:
    """``state`` with its counts moved past every packet still in the outbox.

    A restart's state already covers them; this guards the counts when the state is older than
    the packets (the newest slot damaged after its packets were written, a state file restored
    from a copy): the file counter goes past the highest file number, and an APID's count past
    the count of its newest packet (counts wrap at 14 bits: the newest is the highest file
    number, not the highest count).
    """
    newest: dict[str, tuple[int, int]] = {}
    top = -1
    for name in os.listdir(outbox):
        m = _PACKET_NAME.fullmatch(name)
        if m is None:
            continue
        file_no, apid, seq = int(m[1]), str(int(m[2], 16)), int(m[3])
        top = max(top, file_no)
        if file_no >= state["files"] and file_no > newest.get(apid, (-1, 0))[0]:
            newest[apid] = (file_no, seq)
    state["files"] = max(state["files"], top + 1)
    for apid, (_, seq) in newest.items():
        count = state["seq"].get(apid, 0)
        state["seq"][apid] = count + (seq + 1 - count) % wire.SEQ_MODULO
    return state


def _getter(keys: tuple[str, ...]) -> Any:
    """A C call giving the values of ``keys`` of a dict as a tuple (KeyError if one is missing)."""
    if not keys:
        return lambda d: ()
    if len(keys) == 1:
        return lambda d, k=keys[0]: (d[k],)
    return operator.itemgetter(*keys)


def _floats(row: Sequence[Any]) -> list[float] | np.ndarray:
    """A flat row as floats; a text or an object that is no number becomes MISS."""
    try:
        return np.array(row, dtype=np.float64)
    except (TypeError, ValueError, OverflowError):
        return [_cell(v) for v in row]


def _cell(v: Any) -> float:
    """A scalar cell for the column buffer: a number, or :data:`codec.MISS` when it is not one."""
    if v is None:
        return codec.MISS
    try:
        return float(v)
    except (TypeError, ValueError, OverflowError):
        return codec.MISS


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
