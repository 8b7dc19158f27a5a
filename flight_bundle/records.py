"""Telemetry records on the wire and on disk: JSON objects and CSV rows, always by name.

* JSON: one object per line (file), per datagram (UDP) or per line (TCP):
  ``{"TIME_S": 300.0, "RW1_SPEED": 1200.0, ..., "units": {"RW1_SPEED": "rpm"}}``;
  the ``units`` header is optional.
* CSV: a header row of column names, each optionally with its unit in brackets
  (``RW1_SPEED [rpm]``), then one row per record. The bracketed units become the record's
  ``units`` header, so a file written in the wrong unit is caught by name.

Parsing never raises anything but :class:`TelemetryError`.
"""

from __future__ import annotations

import csv
import io
import json
import re
from collections.abc import Iterator
from pathlib import Path

from flight_bundle.translator import UNITS_KEY
from schemas.errors import TelemetryError

_HEADER = re.compile(r"^\s*([^\[\]]+?)\s*(?:\[([^\]]*)\])?\s*$")


def parse_json_record(text: str | bytes) -> dict[str, object]:
    """One JSON telemetry record.

    Raises:
        TelemetryError: not JSON, or not an object of named columns.
    """
    try:
        record = json.loads(text)
    except (ValueError, UnicodeDecodeError) as exc:
        shown = text[:80] if isinstance(text, str) else text[:80].decode("utf-8", "replace")
        raise TelemetryError(f"telemetry: not a JSON record ({exc}): {shown!r}") from exc
    if not isinstance(record, dict):
        raise TelemetryError(
            f"telemetry: expected a JSON object of named columns, got {type(record).__name__}; "
            "columns are matched by name, never by position"
        )
    return record


def split_header(header: list[str]) -> tuple[list[str], dict[str, str]]:
    """CSV header cells -> (column names, {column: unit} for cells that give one)."""
    names, units = [], {}
    for cell in header:
        match = _HEADER.match(cell)
        if match is None:
            raise TelemetryError(f"telemetry: CSV header cell {cell!r} is not 'NAME' or 'NAME [unit]'")
        name, unit = match.group(1), match.group(2)
        names.append(name)
        if unit is not None:
            units[name] = unit.strip()
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise TelemetryError(f"telemetry: CSV header names columns twice: {dupes}")
    return names, units


def csv_records(lines: Iterator[str]) -> Iterator[dict[str, object] | TelemetryError]:
    """Records of a CSV stream; a bad row yields a :class:`TelemetryError` instead of stopping."""
    reader = csv.reader(lines)
    try:
        header = next(reader)
    except StopIteration:
        return
    names, units = split_header(header)
    for lineno, row in enumerate(reader, start=2):
        if not row:
            continue
        if len(row) != len(names):
            yield TelemetryError(
                f"telemetry: CSV line {lineno}: {len(row)} cells for {len(names)} columns "
                f"{names}; refusing a misaligned row"
            )
            continue
        record: dict[str, object] = dict(zip(names, row, strict=True))
        if units:
            record[UNITS_KEY] = units
        yield record


def file_records(path: Path) -> Iterator[dict[str, object] | TelemetryError]:
    """Records of a telemetry file: ``.csv`` or JSON lines (anything else)."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise TelemetryError(f"{path}: cannot read the telemetry file ({exc})") from exc
    if path.suffix.lower() == ".csv":
        yield from csv_records(iter(io.StringIO(text)))
        return
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            yield parse_json_record(line)
        except TelemetryError as exc:
            yield TelemetryError(f"{path}:{lineno}: {exc}")


def write_csv(path: Path, columns: list[str], units: dict[str, str], rows: list[dict]) -> None:
    """A CSV telemetry file with ``NAME [unit]`` headers (the inverse of :func:`csv_records`)."""
    with Path(path).open("w", encoding="utf-8", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow([f"{c} [{units[c]}]" if c in units else c for c in columns])
        for row in rows:
            writer.writerow([repr(float(row[c])) for c in columns])
