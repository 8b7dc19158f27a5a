"""Replay: run a flight bundle over historical telemetry on the ground, writing the same records.

``pipeline replay BUNDLE TELEMETRY --out DIR`` loads the bundle with the onboard loader
(hashes verified), feeds every telemetry record through the onboard :class:`Runtime` (the same
translator, numpy policy, recommender and downlink encoder the satellite runs) and writes the
packets to ``DIR`` exactly as the satellite's outbox would hold them, plus the decoded tables
(``DIR/replay.parquet``, ``.events.parquet``, ``.schema.json``). ``pipeline downlink compare``
then lines the replay up against the onboard downlink.

Telemetry is a CSV file (``NAME [unit]`` headers), JSON lines, or Parquet (columns named like
the CSV header; a bracketed unit becomes the record's ``units`` header, so a file in the wrong
unit is caught by name as onboard).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from schemas.errors import TelemetryError

REPLAY_TABLE = "replay.parquet"


@dataclass(frozen=True)
class ReplayResult:
    """What a replay did: cycles, refusals, and where the packets and tables went."""

    cycles: int
    recommendations: int
    refused: int
    packets: int
    tables: dict[str, Path]


def parquet_records(path: Path) -> Iterator[dict[str, Any] | TelemetryError]:
    """Records of a Parquet telemetry file (columns ``NAME`` or ``NAME [unit]``).

    Raises:
        TelemetryError: the file cannot be read as Parquet, or its header is malformed.
    """
    import polars as pl

    from flight_bundle.records import split_header
    from flight_bundle.translator import UNITS_KEY

    try:
        frame = pl.read_parquet(path)
    except Exception as exc:  # polars raises several types for a bad file
        raise TelemetryError(f"{path}: cannot read the telemetry as Parquet ({exc})") from exc
    names, units = split_header(frame.columns)
    for row in frame.iter_rows():
        # a null is a column the record does not carry (a partial record), not a value
        record: dict[str, Any] = {n: v for n, v in zip(names, row, strict=True) if v is not None}
        if units:
            record[UNITS_KEY] = units
        yield record


def telemetry_records(path: Path) -> Iterator[dict[str, Any] | TelemetryError]:
    """Records of a CSV, JSON-lines or Parquet telemetry file (by suffix).

    Raises:
        TelemetryError: no such file.
    """
    from flight_bundle.records import file_records

    path = Path(path)
    if not path.is_file():
        raise TelemetryError(
            f"replay: no telemetry file {path}; expected a .csv, .jsonl or .parquet file"
        )
    if path.suffix.lower() in (".parquet", ".pq"):
        return parquet_records(path)
    return file_records(path)


def replay(
    bundle_path: Path, telemetry: Path, out_dir: Path, fmt: str = "ccsds", fsync: bool = False
) -> ReplayResult:
    """Run the bundle's runtime over ``telemetry``; packets (or JSON lines) go to ``out_dir``.

    Args:
        bundle_path: Bundle directory or archive.
        telemetry: CSV, JSON-lines or Parquet telemetry file.
        out_dir: Output directory (created; must not already hold packets).
        fmt: ``ccsds`` (packets + decoded tables) or ``jsonl`` (``decisions.jsonl``...).
        fsync: fsync each packet file (off by default: the ground disk is not a flight disk).

    Raises:
        BundleError: the bundle fails verification.
        TelemetryError: the telemetry file is missing or unreadable.
        PacketError: ``out_dir`` already holds packets (a replay would mix with them).
    """
    from flight_bundle.bundle import load_bundle
    from flight_bundle.downlink import sink_for_bundle
    from flight_bundle.runtime import Runtime
    from flight_bundle.sink import JsonLinesSink
    from schemas.errors import PacketError

    bundle = load_bundle(bundle_path)
    records = telemetry_records(telemetry)
    out_dir = Path(out_dir)
    if out_dir.is_dir() and any(out_dir.glob("*.pkt")):
        raise PacketError(
            f"replay: {out_dir} already holds packets; give an empty or new --out directory"
        )
    clock = _RecordClock(bundle.translator.columns)
    sink = JsonLinesSink(out_dir) if fmt == "jsonl" else sink_for_bundle(bundle, out_dir, fsync=fsync)
    runtime = Runtime(bundle, sink, clock=clock)
    runtime.event("start", {"source": str(telemetry), "version": bundle.manifest.bundle_version,
                            "replay": True})
    try:
        for record in records:
            clock.see(record)
            runtime.cycle(record)
    finally:
        runtime.event("stop", {"cycles": runtime.stats.cycles, "reason": "end of telemetry"})
        sink.close()
    tables: dict[str, Path] = {}
    packets = len(list(out_dir.glob("*.pkt")))
    if fmt != "jsonl":
        from pipeline.downlink.decode import decode, write_tables

        tables = write_tables(decode([out_dir]), out_dir / REPLAY_TABLE)
    s = runtime.stats
    return ReplayResult(s.cycles, s.recommendations, s.refused, packets, tables)


class _RecordClock:
    """Event time on the ground follows the telemetry (the last record's time), not the wall.

    Onboard, events are stamped with the wall clock, which is the telemetry time; on the ground
    the wall clock is years later, so the replay stamps events with the last record's time
    (the bundle's ``time`` column, converted to seconds).
    """

    def __init__(self, columns: Any) -> None:
        self.t = 0.0
        self._time = [(c.column, c.si_factor) for c in columns if c.signal == "time"]

    def see(self, record: Any) -> None:
        if isinstance(record, dict):
            for column, factor in self._time:
                try:
                    self.t = float(record[column]) * factor
                    return
                except (KeyError, TypeError, ValueError):
                    continue

    def __call__(self) -> float:
        return self.t
