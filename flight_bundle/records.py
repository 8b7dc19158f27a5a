"""Telemetry records on the wire and on disk: JSON objects and CSV rows, always by name.

* JSON: one object per line (file), per datagram (UDP) or per line (TCP):
  ``{"TIME_S": 300.0, "RW1_SPEED": 1200.0, ..., "units": {"RW1_SPEED": "rpm"}}``;
  the ``units`` header is optional.
* CSV: a header row of column names, each optionally with its unit in brackets
  (``RW1_SPEED [rpm]``), then one row per line; an empty cell is a column the row does not
  carry (a partial record). The bracketed units become the record's
  ``units`` header, so a file written in the wrong unit is caught by name; a dimensioned column
  without a bracket is refused (:class:`~flight_bundle.unit_book.UnitBook`), never assumed.

Input is bounded and parsing is total: a record longer than :data:`MAX_RECORD_BYTES`, JSON
nested deeper than :data:`MAX_JSON_DEPTH`, a number that is not a finite float, a line that is
not UTF-8 or a CSV row that does not parse is refused with a :class:`RefusedRecordError` that names
its reason (one of :data:`REASONS`) and, in files, its line number. A bad CSV line never takes
the lines after it along: every line is parsed on its own (a quoted cell cannot span lines).

Parsing never raises anything but :class:`TelemetryError`.
"""

from __future__ import annotations

import csv
import json
import math
import re
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import BinaryIO

import numpy as np

from flight_bundle.translator import UNITS_KEY
from schemas.errors import TelemetryError

#: [bytes] Longest record accepted (a datagram, a TCP line, a line of a file).
MAX_RECORD_BYTES = 16_384
#: Deepest nesting of JSON arrays and objects accepted in a record.
MAX_JSON_DEPTH = 16
#: Largest magnitude a number may have (the largest finite float).
_MAX_FLOAT = float(np.finfo(np.float64).max)
_BOM = b"\xef\xbb\xbf"

#: Why a record is refused before translation (:attr:`RefusedRecordError.reason`).
REASONS = {
    "too_large": f"longer than {MAX_RECORD_BYTES} bytes",
    "too_deep": f"JSON nested deeper than {MAX_JSON_DEPTH} levels",
    "not_utf8": "not UTF-8 text",
    "not_json": "not a JSON value",
    "not_object": "not a JSON object of named columns",
    "duplicate_key": "a JSON object that names a key twice (which value is meant is unknown)",
    "non_finite": "a number that is not finite (NaN, Infinity, or beyond the float range)",
    "csv_syntax": "a CSV line that does not parse (an unbalanced quote)",
    "csv_misaligned": "a CSV row whose cell count differs from the header's",
    "csv_header": "a CSV file whose header cannot be read",
    "unit_missing": "a CSV header without the unit of a dimensioned column",
}

_HEADER = re.compile(r"^\s*([^\[\]]+?)\s*(?:\[([^\]]*)\])?\s*$")
_QUOTE_BLANK = re.compile(r'"[ \t\n\r]')
_JSON_STRING = re.compile(r'"(?:[^"\\]|\\.)*"', re.DOTALL)


class RefusedRecordError(TelemetryError):
    """A record refused before translation, with its reason (a key of :data:`REASONS`)."""

    def __init__(self, reason: str, message: str):
        super().__init__(message)
        self.reason = reason


def _shown(text: str | bytes) -> str:
    return repr(text[:80] if isinstance(text, str) else text[:80].decode("utf-8", "replace"))


def _depth(text: str) -> int:
    """Deepest nesting of ``[`` and ``{`` outside JSON strings (no recursion)."""
    bare = _JSON_STRING.sub("", text).encode("utf-8", "replace")
    codes = np.frombuffer(bare, dtype=np.uint8)
    steps = np.isin(codes, (91, 123)).astype(np.int32) - np.isin(codes, (93, 125))
    return int(np.cumsum(steps).max(initial=0))


def _parse_constant(name: str) -> float:
    raise RefusedRecordError("non_finite", f"telemetry: the record holds {name}, which is not finite")


def parse_json_record(text: str | bytes) -> dict[str, object]:
    """One JSON telemetry record.

    Raises:
        RefusedRecordError: too long, not UTF-8, too deeply nested, not JSON, not an object, or a
            top-level value that is not a finite number (by column name).
    """
    if len(text) > MAX_RECORD_BYTES:
        raise RefusedRecordError(
            "too_large", f"telemetry: record of {len(text)} bytes, more than {MAX_RECORD_BYTES}: "
            f"{_shown(text)}"
        )
    if isinstance(text, bytes | bytearray):
        try:
            text = bytes(text).removeprefix(_BOM).decode("utf-8")
        except UnicodeDecodeError as exc:
            raise RefusedRecordError(
                "not_utf8", f"telemetry: record is not UTF-8 ({exc}): {_shown(text)}"
            ) from exc
    if text.count("[") + text.count("{") > MAX_JSON_DEPTH and _depth(text) > MAX_JSON_DEPTH:
        raise RefusedRecordError(
            "too_deep", f"telemetry: JSON nested deeper than {MAX_JSON_DEPTH} levels: {_shown(text)}"
        )
    try:
        record = _DECODER.decode(text)
    except RefusedRecordError:
        raise
    except (ValueError, RecursionError) as exc:
        raise RefusedRecordError(
            "not_json", f"telemetry: not a JSON record ({exc}): {_shown(text)}"
        ) from exc
    if not isinstance(record, dict):
        raise RefusedRecordError(
            "not_object",
            f"telemetry: expected a JSON object of named columns, got {type(record).__name__}; "
            "columns are matched by name, never by position",
        )
    if not _surely_unique(text, record):
        _PAIRS_DECODER.decode(text)  # raises naming the key
    bad = [k for k, v in record.items() if _not_finite(v)]
    if bad:
        raise RefusedRecordError(
            "non_finite",
            f"telemetry: column(s) {bad[:8]} hold a number that is not finite or beyond the "
            f"float range (|x| <= {_MAX_FLOAT:.4g})",
        )
    return record


def _surely_unique(text: str, record: dict) -> bool:
    """True when no object of ``text`` can name a key twice (a cheap, sound test).

    Without a quote followed by a blank, every key's colon follows its closing quote, so
    ``text.count('":')`` is at least the number of key/value pairs anywhere; if it equals the
    distinct keys of the record and of its ``units`` header, there is no duplicate. Otherwise the
    caller re-parses with :func:`_unique_pairs` to find out.
    """
    if _QUOTE_BLANK.search(text) is not None:
        return False
    units = record.get(UNITS_KEY)  # other nested objects take the exact path
    keys = len(record) + (len(units) if type(units) is dict else 0)
    return text.count('":') == keys


def _unique_pairs(pairs: list[tuple[str, object]]) -> dict[str, object]:
    record = dict(pairs)
    if len(record) != len(pairs):
        seen: set[str] = set()
        twice = sorted({k for k, _ in pairs if k in seen or seen.add(k)})
        raise RefusedRecordError(
            "duplicate_key", f"telemetry: the record names {twice[:8]} twice; refused, as which "
            "value is meant is unknown"
        )
    return record


_DECODER = json.JSONDecoder(parse_constant=_parse_constant)
_PAIRS_DECODER = json.JSONDecoder(parse_constant=_parse_constant, object_pairs_hook=_unique_pairs)


def _not_finite(value: object) -> bool:
    kind = type(value)
    if kind is float:
        return not math.isfinite(value)  # type: ignore[arg-type]
    if kind is int:
        return not -_MAX_FLOAT <= value <= _MAX_FLOAT  # type: ignore[operator]
    return False


# -- CSV -------------------------------------------------------------------------------------


class HeaderUnits(dict):
    """The ``units`` header of a CSV row: {column: unit} for the header cells that give one.

    Its type tells :class:`~flight_bundle.unit_book.UnitBook` that a dimensioned column without an entry had no bracket
    in the header (a JSON record's ``units`` header is optional and need not be complete).
    """


def split_header(header: list[str]) -> tuple[list[str], dict[str, str]]:
    """CSV header cells -> (column names, {column: unit} for cells that give one).

    Raises:
        TelemetryError: a malformed cell or a duplicated name (the strict reading, for files
            read whole such as Parquet; :func:`csv_records` refuses only the bad columns).
    """
    names, units, problems = _read_header(header)
    if problems:
        raise TelemetryError("telemetry: CSV header: " + "; ".join(problems.values()))
    return [n for n in names if n is not None], units


def _read_header(header: list[str]) -> tuple[list[str | None], dict[str, str], dict[str, str]]:
    """Header cells -> (name per cell, None for a refused cell; units; {cell or name: why})."""
    names: list[str | None] = []
    units: dict[str, str] = {}
    problems: dict[str, str] = {}
    for i, cell in enumerate(header, start=1):
        match = _HEADER.match(cell)
        if match is None:
            names.append(None)
            problems[f"cell {i}"] = (
                f"cell {i} {cell[:80]!r} is not 'NAME' or 'NAME [unit]'; column refused"
            )
            continue
        name, unit = match.group(1), match.group(2)
        names.append(name)
        if unit is not None:
            units[name] = unit.strip()
    for name in sorted({n for n in names if n is not None and names.count(n) > 1}):
        cells = [i for i, n in enumerate(names, start=1) if n == name]
        problems[name] = f"column {name!r} is named twice (cells {cells}); column refused"
        names = [None if n == name else n for n in names]
        units.pop(name, None)
    return names, units, problems


def _bounded_lines(fh: BinaryIO) -> Iterator[bytes | None]:
    """Lines of a binary file, each at most :data:`MAX_RECORD_BYTES` (a longer line: None)."""
    while True:
        line = fh.readline(MAX_RECORD_BYTES + 2)
        if not line:
            return
        if len(line) > MAX_RECORD_BYTES + 1 or (
            len(line) == MAX_RECORD_BYTES + 1 and not line.endswith(b"\n")
        ):
            while line and not line.endswith(b"\n"):  # skip to the next line
                line = fh.readline(MAX_RECORD_BYTES)
            yield None
            continue
        yield line


def _decoded(lineno: int, line: bytes | str | None, where: str) -> str | RefusedRecordError:
    if line is None:
        return RefusedRecordError(
            "too_large", f"telemetry: {where}line {lineno}: longer than {MAX_RECORD_BYTES} bytes"
        )
    if isinstance(line, bytes):
        try:
            line = line.decode("utf-8")
        except UnicodeDecodeError as exc:
            return RefusedRecordError("not_utf8", f"telemetry: {where}line {lineno}: not UTF-8 ({exc})")
    if lineno == 1:
        line = line.removeprefix("\ufeff")
    return line.rstrip("\r\n")


def _cells(line: str) -> list[str]:
    if '"' not in line:
        return line.split(",")
    return next(csv.reader((line,), strict=True))


def csv_records(
    lines: Iterable[str | bytes | None], where: str = "", on_header=None,
) -> Iterator[dict[str, object] | TelemetryError]:
    """Records of a CSV stream, one per line; a bad line yields a :class:`RefusedRecordError`.

    Args:
        lines: The lines (text, UTF-8 bytes, or None for a line over the size limit).
        where: Prefix for messages (the file's path and a colon).
        on_header: Called with {cell or column: why} when header cells are refused (the
            rest of the header is used).
    """
    names: list[str | None] | None = None
    units = HeaderUnits()
    header_error: RefusedRecordError | None = None
    for lineno, raw in enumerate(lines, start=1):
        line = _decoded(lineno, raw, where)
        if names is None and header_error is None:
            if isinstance(line, RefusedRecordError):
                header_error = RefusedRecordError("csv_header", f"{line}; every row refused")
                continue
            try:
                cells = _cells(line)
            except csv.Error as exc:
                header_error = RefusedRecordError(
                    "csv_header", f"telemetry: {where}line 1: CSV header does not parse ({exc}); "
                    "every row refused"
                )
                continue
            names, header_units, problems = _read_header(cells)
            units.update(header_units)
            if problems and on_header is not None:
                on_header(problems)
            continue
        if isinstance(line, RefusedRecordError):
            yield line
            continue
        if not line.strip():
            continue
        if header_error is not None:
            yield RefusedRecordError(header_error.reason, f"{where}line {lineno}: {header_error}")
            continue
        try:
            row = _cells(line)
        except csv.Error as exc:
            yield RefusedRecordError(
                "csv_syntax", f"telemetry: {where}line {lineno}: CSV row does not parse ({exc}); "
                "refused, the next line is read on its own"
            )
            continue
        if len(row) != len(names):
            yield RefusedRecordError(
                "csv_misaligned",
                f"telemetry: {where}line {lineno}: {len(row)} cells for {len(names)} columns; "
                "refusing a misaligned row",
            )
            continue
        # an empty cell is a column this row does not carry (a partial record: another beacon
        # type), never a zero; the translator decides whether its latest value may stand in
        record: dict[str, object] = {
            n: v for n, v in zip(names, row, strict=True) if n is not None and v.strip()}
        record[UNITS_KEY] = units
        yield record


def file_records(path: Path, on_header=None) -> Iterator[dict[str, object] | TelemetryError]:
    """Records of a telemetry file: ``.csv`` or JSON lines (anything else).

    Raises:
        TelemetryError: the file cannot be opened (a bad line is a yielded refusal).
    """
    path = Path(path)
    try:
        fh = path.open("rb")
    except OSError as exc:
        raise TelemetryError(f"{path}: cannot read the telemetry file ({exc})") from exc
    with fh:
        lines = _bounded_lines(fh)
        if path.suffix.lower() == ".csv":
            yield from csv_records(lines, where=f"{path}: ", on_header=on_header)
            return
        for lineno, raw in enumerate(lines, start=1):
            if raw is not None and not raw.strip():
                continue
            try:
                if raw is None:
                    raise RefusedRecordError("too_large", f"longer than {MAX_RECORD_BYTES} bytes")
                yield parse_json_record(raw.removeprefix(_BOM) if lineno == 1 else raw)
            except RefusedRecordError as exc:
                yield RefusedRecordError(exc.reason, f"{path}:{lineno}: {exc}")


def write_csv(path: Path, columns: list[str], units: dict[str, str], rows: list[dict]) -> None:
    """A CSV telemetry file with ``NAME [unit]`` headers (the inverse of :func:`csv_records`)."""
    with Path(path).open("w", encoding="utf-8", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow([f"{c} [{units[c]}]" if c in units else c for c in columns])
        for row in rows:
            writer.writerow([repr(float(row[c])) for c in columns])
