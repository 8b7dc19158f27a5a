"""Where the serve loop hands its records: the downlink encoder, or JSON lines meanwhile.

The serve loop talks to a :class:`Sink`: ``decision(record)`` per cycle, ``event(record)`` for
commands, health lines, refusals and swaps, ``close()`` at shutdown. :func:`open_sink` returns
the downlink encoder's sink (CCSDS packets, ``flight_bundle.downlink``) when it is installed
and a :class:`JsonLinesSink` (``decisions.jsonl``, ``events.jsonl``) otherwise.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Protocol

from schemas.errors import BundleError


class Sink(Protocol):
    def decision(self, record: dict[str, Any]) -> None: ...

    def event(self, record: dict[str, Any]) -> None: ...

    def close(self) -> None: ...


def _clean(value: Any) -> Any:
    """Non-finite floats become None so every line is strict JSON."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    return value


class JsonLinesSink:
    """``decisions.jsonl`` and ``events.jsonl`` in the outbox, one record per line, flushed.

    Args:
        outbox: The outbox directory (created if needed).
    """

    def __init__(self, outbox: Path):
        self.outbox = Path(outbox)
        self.outbox.mkdir(parents=True, exist_ok=True)
        self._decisions = (self.outbox / "decisions.jsonl").open("a", encoding="utf-8")
        self._events = (self.outbox / "events.jsonl").open("a", encoding="utf-8")

    def decision(self, record: dict[str, Any]) -> None:
        self._decisions.write(json.dumps(_clean(record), allow_nan=False) + "\n")
        self._decisions.flush()

    def event(self, record: dict[str, Any]) -> None:
        self._events.write(json.dumps(_clean(record), allow_nan=False) + "\n")
        self._events.flush()

    def close(self) -> None:
        self._decisions.close()
        self._events.close()


def open_sink(outbox: Path, bundle: Any, fmt: str = "ccsds") -> Sink:
    """The downlink encoder's sink for ``bundle`` if the encoder is installed, else JSON lines.

    ``fmt="jsonl"`` asks for JSON lines anyway (debugging, tests that read the outbox live).
    """
    if fmt == "jsonl":
        return JsonLinesSink(outbox)
    if fmt != "ccsds":
        raise BundleError(f"outbox format {fmt!r}: expected 'ccsds' (packets) or 'jsonl'")
    from flight_bundle.downlink import sink_for_bundle

    return sink_for_bundle(bundle, Path(outbox))
