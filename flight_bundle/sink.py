"""Where the serve loop hands its records: the downlink encoder, or JSON lines for debugging.

The serve loop talks to a :class:`Sink`: ``decision(record)`` per cycle, ``event(record)`` for
commands, health lines, refusals and swaps, ``close()`` at shutdown. :func:`open_sink` picks
the implementation from the ``--outbox-format``: the downlink encoder's CCSDS packets
(:func:`flight_bundle.downlink.sink_for_bundle`) or a :class:`JsonLinesSink`
(``decisions.jsonl``, ``events.jsonl``), which is readable while the loop runs.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Protocol

from flight_bundle.bundle import Bundle
from flight_bundle.downlink import sink_for_bundle
from schemas.errors import BundleError

#: The outbox formats :func:`open_sink` knows.
FORMATS = ("ccsds", "jsonl")


class Sink(Protocol):
    """What the runtime writes its records to."""

    def decision(self, record: Mapping[str, object]) -> None: ...

    def event(self, record: Mapping[str, object]) -> None: ...

    def close(self) -> None: ...


def _clean(value: object) -> object:
    """Non-finite floats become None so every line is strict JSON."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, Mapping):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    return value


class JsonLinesSink:
    """``decisions.jsonl`` and ``events.jsonl`` in the outbox, one record per line, flushed.

    One time base, as in the downlink: an event's ``time_s`` is mission time, the ``time_s``
    of the last decision written before it (null before the first one); the time its sender
    stamped (the onboard clock, Unix time on a host computer) is kept as ``clock_s``.

    Args:
        outbox: The outbox directory (created if needed).
    """

    def __init__(self, outbox: Path):
        self.outbox = Path(outbox)
        self.outbox.mkdir(parents=True, exist_ok=True)
        self._decisions = (self.outbox / "decisions.jsonl").open("a", encoding="utf-8")
        self._events = (self.outbox / "events.jsonl").open("a", encoding="utf-8")
        self._last_time: float | None = None  # mission time of the last decision

    def decision(self, record: Mapping[str, object]) -> None:
        t = record.get("time_s")
        if isinstance(t, int | float) and not isinstance(t, bool) and math.isfinite(t):
            self._last_time = float(t)
        self._decisions.write(json.dumps(_clean(record), allow_nan=False) + "\n")
        self._decisions.flush()

    def event(self, record: Mapping[str, object]) -> None:
        stamped = {**record, "time_s": self._last_time, "clock_s": record.get("time_s")}
        self._events.write(json.dumps(_clean(stamped), allow_nan=False) + "\n")
        self._events.flush()

    def close(self) -> None:
        self._decisions.close()
        self._events.close()


def open_sink(outbox: Path, bundle: Bundle, fmt: str = "ccsds") -> Sink:
    """The sink for ``fmt``: ``"ccsds"`` (downlink packets laid out for ``bundle``) or ``"jsonl"``.

    Raises:
        BundleError: ``fmt`` is neither.
    """
    if fmt == "ccsds":
        return sink_for_bundle(bundle, Path(outbox))
    if fmt == "jsonl":
        return JsonLinesSink(Path(outbox))
    raise BundleError(
        f"outbox format {fmt!r}: expected one of {list(FORMATS)} (ccsds: downlink packets; "
        "jsonl: decisions.jsonl and events.jsonl, for debugging)"
    )
