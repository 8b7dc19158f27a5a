"""Writing ingested beacons: Parquet for analysis and ``pipeline replay``, CSV or JSON lines for
``flight-bundle serve --telemetry FILE``.

Every format names each telemetry column as the mission does and carries its unit the way the
reader of that format expects it: ``NAME [unit]`` column names in Parquet and in the CSV header,
a ``units`` header object on each JSON line. A column a frame does not carry is empty (Parquet
null, an empty CSV cell) or absent (JSON), never a zero. Three more columns say where each
record came from: :data:`FRAME` (the frame's position in the input), :data:`STATION_TIME` (UTC,
ISO 8601, empty when the input does not say) and :data:`STATION`.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

from flight_bundle.translator import UNITS_KEY
from pipeline.beacons.ingest import Ingest
from schemas.errors import ConfigError, Problem

FRAME = "satnogs_frame"
STATION_TIME = "satnogs_station_time"
STATION = "satnogs_station"
FORMATS = ("parquet", "csv", "jsonl")


def header(column: str, unit: str) -> str:
    """``NAME [unit]``, or ``NAME`` for a dimensionless column."""
    return f"{column} [{unit}]" if unit and unit != "dimensionless" else column


def format_for(path: Path, fmt: str | None) -> str:
    """The output format: ``fmt``, else the file's suffix (``.parquet``, ``.csv``, ``.jsonl``).

    Raises:
        ConfigError: an unknown format, or a suffix that says none.
    """
    if fmt is None:
        fmt = {".parquet": "parquet", ".pq": "parquet", ".csv": "csv", ".jsonl": "jsonl",
               ".json": "jsonl"}.get(Path(path).suffix.lower())
        if fmt is None:
            raise ConfigError([Problem("beacons", "--format", f"cannot tell the format of "
                                       f"{path} from its suffix; give --format "
                                       f"{'|'.join(FORMATS)}")])
    if fmt not in FORMATS:
        raise ConfigError([Problem("beacons", "--format", f"expected one of {list(FORMATS)}, "
                                   f"got {fmt!r}")])
    return fmt


def write(result: Ingest, path: Path, fmt: str) -> Path:
    """Write the records of ``result`` to ``path`` in ``fmt`` (see :data:`FORMATS`)."""
    clash = sorted({FRAME, STATION_TIME, STATION} & set(result.columns))
    if clash:
        raise ConfigError([Problem("beacons", "telemetry.columns", f"column(s) {clash} clash "
                                   "with the provenance columns of the beacon output; rename them")])
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    {"parquet": _parquet, "csv": _csv, "jsonl": _jsonl}[fmt](result, path)
    return path


def _when(record) -> str:
    t = record.station_time
    return "" if t is None else t.strftime("%Y-%m-%dT%H:%M:%S.%fZ").replace(".000000Z", "Z")


def _parquet(result: Ingest, path: Path) -> None:
    import polars as pl

    data: dict[str, pl.Series] = {
        FRAME: pl.Series(FRAME, [r.frame for r in result.records], dtype=pl.Int64),
        STATION_TIME: pl.Series(STATION_TIME, [_when(r) or None for r in result.records],
                                dtype=pl.String),
        STATION: pl.Series(STATION, [r.station for r in result.records], dtype=pl.String),
    }
    for column in result.columns:
        name = header(column, result.units[column])
        data[name] = pl.Series(name, [r.values.get(column) for r in result.records],
                               dtype=pl.Float64)
    pl.DataFrame(data).write_parquet(path)


def _csv(result: Ingest, path: Path) -> None:
    with path.open("w", encoding="utf-8", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow([FRAME, STATION_TIME, STATION,
                         *(header(c, result.units[c]) for c in result.columns)])
        for r in result.records:
            writer.writerow([r.frame, _when(r), r.station or "",
                             *(repr(r.values[c]) if c in r.values else "" for c in result.columns)])


def _jsonl(result: Ingest, path: Path) -> None:
    with path.open("w", encoding="utf-8") as fh:
        for r in result.records:
            line: dict[str, object] = {FRAME: r.frame}
            if r.station_time is not None:
                line[STATION_TIME] = _when(r)
            if r.station is not None:
                line[STATION] = r.station
            line.update({c: r.values[c] for c in result.columns if c in r.values})
            units = {c: result.units[c] for c in result.columns
                     if c in r.values and result.units[c] not in ("", "dimensionless")}
            if units:
                line[UNITS_KEY] = units
            fh.write(json.dumps(line) + "\n")
