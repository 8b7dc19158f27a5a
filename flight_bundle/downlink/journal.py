"""The open window's write-ahead: every queued decision row appended to ``.window`` in the outbox.

The encoder keeps a pass window of rows in memory until the window ends. A crash (kill -9, an
out-of-memory kill) would lose them. So each row is also appended to the journal, one
``os.write`` on a descriptor kept open, before the record is counted as queued; a flush
truncates it once the window's packets exist. At the next start the encoder reads the journal
back and sends the rows it holds as a window of their own, with a ``downlink_recovered`` event
(rows recovered, and the bytes of a torn last entry: the row being appended when the process
died, reported lost).

The journal is not fsynced per row: a process crash loses nothing (the kernel keeps what was
written), a power cut loses what the filesystem had not yet written of the open window.

File: a header ``b"DLW1"``, u32 layout id, u32 row width (big-endian); then entries, each
u32 length, u32 CRC-32 of the payload, payload = ``width`` float64 (native order, the row) and
optionally the row's problems as UTF-8 JSON; or, with the length's top bit set, one queued
event as JSON (events are journaled too: a refusal is never lost with the window). The ground
reads it too (``pipeline downlink decode`` reports the rows of a journal found in an outbox as
not yet sent, cause crash).
"""

from __future__ import annotations

import json
import os
import struct
import zlib
from array import array
from dataclasses import dataclass, field
from pathlib import Path

from flight_bundle.downlink import codec

JOURNAL_FILE = ".window"
MAGIC = b"DLW1"
HEAD = struct.Struct(">4sII")
ENTRY = struct.Struct(">II")
#: Set in an entry's length: the payload is one event as JSON, not a row.
EVENT_BIT = 0x8000_0000
#: [B] Largest entry the reader accepts (a damaged length is not followed further).
MAX_ENTRY = 1 << 20


@dataclass
class Recovered:
    """What a journal held: its rows (floats) and their problems, and what could not be read."""

    layout_id: int | None
    width: int
    rows: list[list[float]] = field(default_factory=list)
    problems: list[list[str]] = field(default_factory=list)
    events: list[dict] = field(default_factory=list)
    torn_bytes: int = 0  # bytes after the last whole entry (a row being written, or damage)
    note: str | None = None  # why nothing could be read (foreign header)


def read_journal(path: Path) -> Recovered | None:
    """The journal at ``path``, None when there is none (or it is empty). Never raises on damage."""
    try:
        data = Path(path).read_bytes()
    except OSError:
        return None
    if not data:
        return None
    if len(data) < HEAD.size or data[:4] != MAGIC:
        return Recovered(None, 0, torn_bytes=len(data), note=f"{len(data)} bytes without the journal header")
    _, layout_id, width = HEAD.unpack_from(data)
    if width == 0 or width > MAX_ENTRY // 8:
        return Recovered(None, 0, torn_bytes=len(data), note=f"journal header names {width} columns")
    out = Recovered(layout_id, width)
    pos, n = HEAD.size, len(data)
    while pos < n:
        if n - pos < ENTRY.size:
            break
        length, crc = ENTRY.unpack_from(data, pos)
        is_event = bool(length & EVENT_BIT)
        length &= ~EVENT_BIT
        end = pos + ENTRY.size + length
        if (length < 8 * width and not is_event) or length > MAX_ENTRY or end > n:
            break
        payload = data[pos + ENTRY.size : end]
        if zlib.crc32(payload) != crc:
            break
        pos = end
        if is_event:
            try:
                event = json.loads(payload)
            except ValueError:
                event = None
            out.events.append(event if isinstance(event, dict) else {
                "time_s": None, "kind": "downlink_state", "detail": "an event of the write-ahead damaged"})
            continue
        row = array("d")
        row.frombytes(payload[: 8 * width])
        out.rows.append(row.tolist())
        problems: list[str] = []
        if length > 8 * width:
            try:
                parsed = json.loads(payload[8 * width :])
                problems = [str(p) for p in parsed] if isinstance(parsed, list) else [str(parsed)]
            except ValueError:
                problems = ["(problems of this row damaged in the write-ahead)"]
        out.problems.append(problems)
    out.torn_bytes = n - pos
    return out


class Journal:
    """The write-ahead of one outbox's open window (the file stays open, appended per row).

    Args:
        outbox: the outbox directory.
        layout_id: the layout the rows are laid out for.
        width: floats per row.
    """

    def __init__(self, outbox: Path, layout_id: int, width: int) -> None:
        self.path = Path(outbox) / JOURNAL_FILE
        self.width = width
        self._head = HEAD.pack(MAGIC, layout_id, width)
        self._fd: int | None = None
        self.rows = 0
        #: Why the last append failed (a full or read-only outbox), None while appends work:
        #: the window is then held in memory only (the encoder says so in an event).
        self.failed: str | None = None

    def open(self) -> None:
        """Start an empty journal (after what the old one held was taken back); a failure is
        noted in :attr:`failed` (the encoder runs on without a write-ahead)."""
        try:
            self._fd = os.open(self.path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
            os.write(self._fd, self._head)
        except OSError as exc:
            self.failed = f"{self.path}: {exc}"
        self.rows = 0

    def append(self, row: list, problems: list[str]) -> None:
        """One row (``width`` numbers; anything else written as missing) and its problems."""
        try:
            payload = array("d", row).tobytes()
        except (TypeError, ValueError, OverflowError):
            payload = array("d", [_number(v) for v in row]).tobytes()
        if problems:
            payload += json.dumps(problems).encode()
        self._put(ENTRY.pack(len(payload), zlib.crc32(payload)) + payload)

    def append_event(self, event: dict) -> None:
        """One queued event (JSON; what JSON cannot hold is written as its text)."""
        payload = json.dumps(event, default=str).encode()[:MAX_ENTRY]
        self._put(ENTRY.pack(len(payload) | EVENT_BIT, zlib.crc32(payload)) + payload)

    def _put(self, entry: bytes) -> None:
        """Append one entry; a failing write is noted in :attr:`failed`, never raised (the
        record stays queued in memory)."""
        try:
            if self._fd is None:
                raise OSError(f"{self.path}: not open")
            os.write(self._fd, entry)
            self.rows += 1
            self.failed = None
        except OSError as exc:
            self.failed = f"{self.path}: {exc}"

    def clear(self) -> None:
        """The window's packets exist: the journal holds nothing any more."""
        if self.rows and self._fd is not None:
            try:
                os.ftruncate(self._fd, HEAD.size)
                os.lseek(self._fd, HEAD.size, os.SEEK_SET)
            except OSError as exc:
                self.failed = f"{self.path}: {exc}"
            self.rows = 0

    def close(self, remove: bool) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
        if remove:
            self.path.unlink(missing_ok=True)


def _number(v: object) -> float:
    """A cell as the column buffer takes it: a number, else :data:`codec.MISS`."""
    if v is None:
        return codec.MISS
    try:
        return float(v)  # type: ignore[arg-type]
    except (TypeError, ValueError, OverflowError):
        return codec.MISS
