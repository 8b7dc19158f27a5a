"""Beacon frames as they come to the ground: hex per line, or a SatNOGS DB export.

Three input forms, told apart by the file's suffix:

* ``.json``: the SatNOGS DB telemetry API's objects (a list, or a page ``{"results": [...]}``),
  each with ``frame`` (hex) and ``timestamp`` (UTC, ISO 8601, the station's reception time);
  ``norad_cat_id``, ``station_id`` and ``observer`` are kept when present;
* ``.csv``: the SatNOGS DB data export, one ``timestamp|frame`` row per line (no header; a
  header row naming ``timestamp`` and ``frame`` is also read, with ``|`` or ``,``);
* anything else: one hex frame per line; blank lines and ``#`` comments are skipped.

A line or element that does not give a frame is refused with its position and the reason,
never fatal: the rest of the file is read.
"""

from __future__ import annotations

import binascii
import csv
import json
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

from schemas.errors import TelemetryError

#: [bytes] Longest frame accepted (SatNOGS frames are a few hundred bytes).
MAX_FRAME_BYTES = 8192


@dataclass(frozen=True)
class Frame:
    """One received frame.

    Attributes:
        index: Its position in the input: line number (hex, CSV) or element number (JSON),
            counted from 1.
        data: The frame's bytes.
        station_time: When the station received it (UTC), None when the input does not say.
        station: The receiving station (SatNOGS station id or observer), when the input says.
        norad_id: The satellite the export files it under, when the input says.
    """

    index: int
    data: bytes
    station_time: datetime | None = None
    station: str | None = None
    norad_id: int | None = None


@dataclass(frozen=True)
class Refusal:
    """A frame (or input line) left out, with the reason.

    Attributes:
        index: Its position in the input (as :attr:`Frame.index`).
        reason: Why, in a sentence.
    """

    index: int
    reason: str


def parse_hex(text: str) -> bytes:
    """The bytes of a hex frame (spaces allowed, either case, an optional ``0x``).

    Raises:
        ValueError: not hex, odd length, empty or too long.
    """
    cleaned = "".join(text.split()).removeprefix("0x").removeprefix("0X")
    if not cleaned:
        raise ValueError("empty frame")
    if len(cleaned) > 2 * MAX_FRAME_BYTES:
        raise ValueError(f"frame of {len(cleaned) // 2} bytes, more than {MAX_FRAME_BYTES}")
    if len(cleaned) % 2:
        raise ValueError(f"odd number of hex digits ({len(cleaned)}): a truncated byte")
    try:
        return binascii.unhexlify(cleaned)
    except binascii.Error as exc:
        bad = next((c for c in cleaned if c not in "0123456789abcdefABCDEF"), "?")
        raise ValueError(f"not hex (character {bad!r})") from exc


def parse_time(text: object) -> datetime:
    """A station timestamp (ISO 8601 or ``YYYY-mm-dd HH:MM:SS``), UTC unless it says otherwise.

    Raises:
        ValueError: not a timestamp.
    """
    if not isinstance(text, str):
        raise ValueError(f"timestamp {str(text)[:64]!r} is not text")
    shown = text if len(text) <= 64 else text[:64] + "..."
    try:
        when = datetime.fromisoformat(text.strip().replace("Z", "+00:00"))
    except ValueError as exc:
        raise ValueError(f"timestamp {shown!r} is not ISO 8601 (e.g. 2026-10-07T11:25:15Z)") from exc
    try:
        return when.replace(tzinfo=UTC) if when.tzinfo is None else when.astimezone(UTC)
    except OverflowError as exc:  # a local time at the edge of the calendar
        raise ValueError(f"timestamp {shown!r} is outside the years 1-9999 in UTC") from exc


def read_frames(path: Path) -> tuple[list[Frame], list[Refusal]]:
    """The frames of a hex, SatNOGS DB JSON or SatNOGS DB CSV file, and what was refused.

    Raises:
        TelemetryError: the file cannot be read at all (missing, not UTF-8, JSON that does not
            parse or is not a list of frames).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")
    except FileNotFoundError as exc:
        raise TelemetryError(f"{path}: no such frames file; expected hex lines, or a SatNOGS DB "
                             "export (.json or .csv)") from exc
    except (OSError, UnicodeDecodeError) as exc:
        raise TelemetryError(f"{path}: cannot read the frames file ({exc})") from exc
    suffix = path.suffix.lower()
    if suffix == ".json":
        return _json_frames(path, text)
    if suffix == ".csv":
        return _csv_frames(text)
    return _hex_frames(text)


def _hex_frames(text: str) -> tuple[list[Frame], list[Refusal]]:
    frames: list[Frame] = []
    refused: list[Refusal] = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        try:
            frames.append(Frame(lineno, parse_hex(line)))
        except ValueError as exc:
            refused.append(Refusal(lineno, f"line {lineno}: {exc}"))
    return frames, refused


def _csv_frames(text: str) -> tuple[list[Frame], list[Refusal]]:
    frames: list[Frame] = []
    refused: list[Refusal] = []
    lines = text.splitlines()
    first = next((line for line in lines if line.strip()), "")
    delimiter = "|" if "|" in first or "," not in first else ","
    columns = (0, 1)
    header = [c.strip().lower() for c in first.split(delimiter)]
    has_header = "frame" in header and "timestamp" in header
    if has_header:
        columns = (header.index("timestamp"), header.index("frame"))
    seen_header = False
    for lineno, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        if has_header and not seen_header:
            seen_header = True
            continue
        try:
            cells = next(csv.reader((line,), delimiter=delimiter, strict=True))
        except csv.Error as exc:
            refused.append(Refusal(lineno, f"line {lineno}: does not parse ({exc})"))
            continue
        if len(cells) <= max(columns):
            refused.append(Refusal(lineno, f"line {lineno}: expected 'timestamp{delimiter}frame', "
                                           f"got {len(cells)} cell(s)"))
            continue
        try:
            when = parse_time(cells[columns[0]])
            data = parse_hex(cells[columns[1]])
        except ValueError as exc:
            refused.append(Refusal(lineno, f"line {lineno}: {exc}"))
            continue
        frames.append(Frame(lineno, data, station_time=when))
    return frames, refused


def _json_frames(path: Path, text: str) -> tuple[list[Frame], list[Refusal]]:
    try:
        doc = json.loads(text)
    except RecursionError as exc:
        raise TelemetryError(f"{path}: JSON nested deeper than the parser's limit; expected the "
                             "SatNOGS DB telemetry export, a list of objects with 'frame' and "
                             "'timestamp'") from exc
    except ValueError as exc:
        raise TelemetryError(f"{path}: not JSON ({exc}); expected the SatNOGS DB telemetry "
                             "export, a list of objects with 'frame' and 'timestamp'") from exc
    items = doc.get("results") if isinstance(doc, dict) else doc
    if not isinstance(items, list):
        raise TelemetryError(f"{path}: expected a list of frames (or a page with 'results'), got "
                             f"{type(doc).__name__}")
    frames: list[Frame] = []
    refused: list[Refusal] = []
    for n, item in enumerate(items, start=1):
        where = f"element {n}"
        if not isinstance(item, dict):
            refused.append(Refusal(n, f"{where}: expected an object with 'frame', got "
                                      f"{type(item).__name__}"))
            continue
        if "frame" not in item:
            refused.append(Refusal(n, f"{where}: no 'frame' key (has {sorted(item)[:8]})"))
            continue
        try:
            data = parse_hex(item["frame"]) if isinstance(item["frame"], str) else None
            if data is None:
                raise ValueError(f"frame is {type(item['frame']).__name__}, not hex text")
            when = parse_time(item["timestamp"]) if item.get("timestamp") is not None else None
        except ValueError as exc:
            refused.append(Refusal(n, f"{where}: {exc}"))
            continue
        station = item.get("station_id", item.get("observer"))
        norad = item.get("norad_cat_id")
        frames.append(Frame(
            n, data, station_time=when, station=None if station is None else str(station),
            norad_id=norad if isinstance(norad, int) and not isinstance(norad, bool) else None,
        ))
    return frames, refused
