"""The downlink encoder's counters on disk: two slots written in turn (ping-pong).

The encoder reserves sequence counts and file numbers before it writes the packets that use
them, once per window. Replacing a file through a temporary name is a journal transaction on
a flash filesystem, and without an fsync a power cut could bring back older counts than the
packets on disk already used.

Here each save overwrites the *older* of two slot files in place (one ``pwrite`` on a
descriptor kept open, ``fsync`` when the encoder's ``fsync`` is on) with a generation number
and a CRC-32. Loading takes the valid slot with the higher generation. A save torn by a crash
leaves the other slot, one reservation older: the packets of the torn reservation were never
written (they follow the save), so resuming from it reuses no count.

The previous release's ``.downlink-state.json`` is read when no slot exists yet, so an outbox
keeps its counts across the upgrade.
"""

from __future__ import annotations

import json
import os
import zlib
from pathlib import Path
from typing import Any

from schemas.errors import PacketError

SLOT_FILES = (".downlink-state.a", ".downlink-state.b")
LEGACY_FILE = ".downlink-state.json"  # written by releases before the slots (one JSON file)


class StateSlots:
    """The two slot files of one outbox.

    Args:
        outbox: the outbox directory.
        fsync: fsync each save before the packets it reserves for are written.
    """

    def __init__(self, outbox: Path, fsync: bool = True) -> None:
        self.outbox = Path(outbox)
        self.fsync = fsync
        self.notes: list[str] = []  # what loading found worth an event (a damaged slot)
        self._fds: list[int | None] = [None, None]
        self._gen = 0
        self._next = 0  # the slot the next save overwrites

    def load(self) -> dict[str, Any]:
        """The newest valid state (``{"seq": {apid: count}, "files": n, ...}``); empty counts
        for a new outbox.

        Raises:
            PacketError: every slot that exists is damaged (or the legacy file is).
        """
        found, damaged = [], []
        for i, name in enumerate(SLOT_FILES):
            path = self.outbox / name
            if not path.exists():
                continue
            try:
                gen, state = _parse(path.read_bytes())
                found.append((gen, i, state))
            except (OSError, ValueError) as exc:
                damaged.append(f"{path}: {exc}")
        if found:
            gen, i, state = max(found)
            self._gen, self._next = gen, 1 - i
            self.notes += [f"downlink state slot damaged ({d}); resumed from {SLOT_FILES[i]}, "
                           f"generation {gen}" for d in damaged]
            return state
        if damaged:
            raise PacketError(
                f"downlink state is damaged ({'; '.join(damaged)}); move the slot files away to "
                "restart the sequence counts at 0 (the ground will report a gap)")
        legacy = self.outbox / LEGACY_FILE
        if not legacy.exists():
            return {"seq": {}, "files": 0}
        try:
            return _checked(json.loads(legacy.read_text()))
        except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
            raise PacketError(
                f"{legacy}: downlink state is damaged ({exc}); move it away to restart the "
                "sequence counts at 0 (the ground will report a gap)"
            ) from exc

    def save(self, state: dict[str, Any]) -> None:
        """Write ``state`` over the older slot (the newer one stays valid until this returns)."""
        self._gen += 1
        body = json.dumps({**state, "gen": self._gen}, sort_keys=True).encode()
        data = body + b"\n%08x\n" % zlib.crc32(body)
        fd = self._fds[self._next]
        if fd is None:
            fd = os.open(self.outbox / SLOT_FILES[self._next], os.O_RDWR | os.O_CREAT, 0o644)
            self._fds[self._next] = fd
        os.pwrite(fd, data, 0)
        os.ftruncate(fd, len(data))  # a shorter state leaves no tail of the longer one
        if self.fsync:
            os.fsync(fd)
        self._next = 1 - self._next

    def close(self) -> None:
        for i, fd in enumerate(self._fds):
            if fd is not None:
                os.close(fd)
                self._fds[i] = None

    def __del__(self) -> None:
        self.close()


def _parse(raw: bytes) -> tuple[int, dict[str, Any]]:
    """(generation, state) of one slot's bytes; ValueError when torn or damaged."""
    body, sep, tail = raw.rstrip(b"\n").rpartition(b"\n")
    if not sep or len(tail) != 8:
        raise ValueError(f"no CRC line ({len(raw)} bytes)")
    try:
        crc = int(tail, 16)
    except ValueError as exc:
        raise ValueError(f"bad CRC line {tail[:16]!r}") from exc
    if zlib.crc32(body) != crc:
        raise ValueError("CRC mismatch (a torn or damaged write)")
    try:
        state = json.loads(body)
        gen = int(state.pop("gen"))
        return gen, _checked(state)
    except (KeyError, TypeError, AttributeError) as exc:
        raise ValueError(f"bad state: {exc!r}") from exc


def _checked(state: dict[str, Any]) -> dict[str, Any]:
    state["seq"] = {str(k): int(v) for k, v in state["seq"].items()}
    state["files"] = int(state["files"])
    if "run" in state:
        state["run"] = int(state["run"])
    return state
