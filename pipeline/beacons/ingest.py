"""Beacon ingest: frames -> decoder fields -> the mission's telemetry columns.

:func:`ingest` reads a frames file (:mod:`pipeline.beacons.frames`), decodes each frame with
the mission's SatNOGS decoder (:mod:`pipeline.beacons.decoder`) and maps the decoder's fields to
telemetry columns through ``telemetry.sources.satnogs.fields`` (:mod:`schemas.sources`). A
beacon type that carries a subset of the mapped fields gives a partial record (the translator
decides whether its signals are fresh enough); nothing is filled in.

Nothing is lost silently, and a bad frame is never fatal. Every frame ends in exactly one of:

* a record (:attr:`Ingest.records`), with notes for any mapped field left out of it (a value
  that is not a number, two fields of one column that disagree);
* refused (:attr:`Ingest.refused`): not hex, the decoder cannot decode it, another satellite's;
* skipped (:attr:`Ingest.skipped`): decoded, but carries none of the mapped fields;
* a duplicate (:attr:`Ingest.duplicates`): the same bytes received by another station; the
  earliest reception is kept.

Records are in reception order (the station's timestamp, then the input's order).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pipeline.beacons.decoder import Decoder, load_decoder
from pipeline.beacons.frames import Frame, Refusal, read_frames
from schemas.conversions import SCALES
from schemas.errors import ConfigError, Problem
from schemas.sources import SatnogsSource

if TYPE_CHECKING:
    from schemas.mission import MissionConfig

SECTION = "telemetry.sources.satnogs"


@dataclass(frozen=True)
class BeaconRecord:
    """One decoded frame in the mission's telemetry columns.

    Attributes:
        frame: The frame's position in the input (:attr:`Frame.index`).
        station_time: When the station received it (UTC), if the input says.
        station: The receiving station, if the input says.
        values: Column -> value, in the column's declared unit (only the columns the frame
            carries).
        origin: Column -> the decoder field (or ``station time``) its value came from.
    """

    frame: int
    station_time: datetime | None
    station: str | None
    values: dict[str, float]
    origin: dict[str, str]


@dataclass
class Ingest:
    """What :func:`ingest` made of a frames file.

    Attributes:
        decoder: The decoder's class name.
        decoder_version: The installed ``satnogs-decoders`` version.
        columns: The telemetry columns the source fills, in the mission's order.
        units: Column -> its declared unit (``""`` for dimensionless).
        frames: Frames read (refused input lines not included).
        records: One per frame that gave values.
        refused: Input lines and frames left out, with the reason.
        skipped: Frames that decoded but carry none of the mapped fields.
        duplicates: (frame, earlier frame with the same bytes) pairs.
        notes: Mapped fields left out of a record, with the reason.
    """

    decoder: str
    decoder_version: str
    columns: list[str]
    units: dict[str, str]
    frames: int = 0
    records: list[BeaconRecord] = field(default_factory=list)
    refused: list[Refusal] = field(default_factory=list)
    skipped: list[Refusal] = field(default_factory=list)
    duplicates: list[tuple[int, int]] = field(default_factory=list)
    notes: list[Refusal] = field(default_factory=list)

    def coverage(self) -> dict[str, int]:
        """Column -> number of records that carry it."""
        return {c: sum(c in r.values for r in self.records) for c in self.columns}


def satnogs_source(config: MissionConfig) -> SatnogsSource:
    """The mission's ``telemetry.sources.satnogs`` section.

    Raises:
        ConfigError: the mission has none.
    """
    source = config.telemetry.sources.satnogs
    if source is None:
        raise ConfigError([Problem(config.name, SECTION, "the mission has no SatNOGS source; add "
                                   "one mapping decoder fields to telemetry columns (see "
                                   "docs/beacons.md)")])
    return source


def resolve_decoder(source: SatnogsSource, name: str | None, mission: str) -> Decoder:
    """The decoder named on the command line or in the mission, its mapped fields checked.

    Raises:
        ConfigError: no name, two names that disagree, an unknown decoder or unknown fields.
    """
    if name is None and source.decoder is None:
        raise ConfigError([Problem(mission, f"{SECTION}.decoder", "no decoder named; give "
                                   "--decoder NAME or set it in the mission")])
    decoder = load_decoder(name or source.decoder or "", where="--decoder" if name else
                           f"{SECTION}.decoder")
    if name is not None and source.decoder is not None and (
            load_decoder(source.decoder, f"{SECTION}.decoder").name != decoder.name):
        raise ConfigError([Problem(mission, f"{SECTION}.decoder", f"the mission's decoder is "
                                   f"{source.decoder!r}, --decoder says {name!r}; its field map "
                                   "is written for its own decoder")])
    unknown = decoder.unknown_fields(list(source.fields))
    if unknown:
        raise ConfigError([
            Problem(mission, f"{SECTION}.fields.{f}",
                    f"decoder {decoder.name} (satnogs-decoders {decoder.version}) reports no "
                    f"field {f!r}{hint}")
            for f, hint in unknown.items()
        ])
    return decoder


def ingest(config: MissionConfig, frames_path: Path, decoder: str | None = None) -> Ingest:
    """Decode a frames file and map it to the mission's telemetry columns.

    Args:
        config: The mission.
        frames_path: Hex lines, or a SatNOGS DB export (``.json``, ``.csv``).
        decoder: The decoder's name (default: the mission's).

    Raises:
        ConfigError: no SatNOGS source, no or unknown decoder, unknown fields, extra missing.
        TelemetryError: the frames file cannot be read at all.
    """
    source = satnogs_source(config)
    dec = resolve_decoder(source, decoder, config.name)
    mapper = _Mapper(source, config)
    mapped = set(source.columns()) | ({mapper.time_column} - {None})
    columns = [c for c in config.telemetry.columns if c in mapped]
    # each column's unit as the bundle's translator expects it (a clock's count: its scale)
    declared = {c.column: c.unit for c in config.translator_config.columns}
    units = {c: declared.get(c, config.telemetry.columns[c].unit) for c in columns}
    frames, refused = read_frames(frames_path)
    result = Ingest(dec.name, dec.version, columns, units, frames=len(frames), refused=refused)
    first: dict[bytes, Frame] = {}
    for frame in sorted(frames, key=_reception):
        if frame.data in first:
            result.duplicates.append((frame.index, first[frame.data].index))
            continue
        first[frame.data] = frame
        if source.norad_id is not None and frame.norad_id not in (None, source.norad_id):
            result.refused.append(Refusal(frame.index, f"frame {frame.index}: filed under NORAD "
                                          f"{frame.norad_id}, the mission's satellite is "
                                          f"{source.norad_id}"))
            continue
        try:
            fields = dec.fields(frame.data)
        except ValueError as exc:
            result.refused.append(Refusal(frame.index, f"frame {frame.index}: {exc}"))
            continue
        record, notes = mapper.record(frame, fields)
        result.notes.extend(notes)
        if record is None:
            result.skipped.append(Refusal(frame.index, f"frame {frame.index}: carries none of the "
                                          f"{len(source.fields)} mapped fields ({len(fields)} "
                                          "fields decoded)"))
            continue
        result.records.append(record)
    for listing in (result.refused, result.skipped, result.notes):
        listing.sort(key=lambda r: r.index)
    result.duplicates.sort()
    return result


def _reception(frame: Frame) -> tuple:
    return (frame.station_time is None, frame.station_time or 0, frame.index)


class _Mapper:
    """Decoder fields -> column values for one source."""

    def __init__(self, source: SatnogsSource, config: MissionConfig):
        self.source = source
        self.by_column: dict[str, list[str]] = {}
        for name, column in source.fields.items():
            self.by_column.setdefault(column, []).append(name)
        # with telemetry.clock's source: station, the time column counts the station's
        # reception time in the clock's scale since its epoch (UTC)
        clock = config.telemetry.clock
        self.time_column: str | None = None
        if clock is not None and clock.source == "station":
            self.time_column = next(c for c, spec in config.telemetry.columns.items()
                                    if spec.feeds == "time")
            self.epoch = clock.epoch
            self.time_factor = SCALES[clock.scale]

    def record(self, frame: Frame, fields: dict[str, Any]) -> tuple[BeaconRecord | None, list]:
        values: dict[str, float] = {}
        origin: dict[str, str] = {}
        notes: list[Refusal] = []
        where = f"frame {frame.index}"
        for column, names in self.by_column.items():
            got: dict[str, float] = {}
            for name in names:
                if name not in fields:
                    continue
                value = _number(fields[name])
                if value is None:
                    notes.append(Refusal(frame.index, f"{where}: field {name!r} is "
                                         f"{_shown(fields[name])}, not a finite number; column "
                                         f"{column!r} left out"))
                    continue
                got[name] = value
            if len(set(got.values())) > 1:
                shown = ", ".join(f"{n}={v:g}" for n, v in got.items())
                notes.append(Refusal(frame.index, f"{where}: fields of column {column!r} "
                                     f"disagree ({shown}); column left out"))
                continue
            if got:
                name, value = next(iter(got.items()))
                values[column] = value
                origin[column] = name
        if not values:
            return None, notes
        if self.time_column is not None:
            if frame.station_time is None:
                notes.append(Refusal(frame.index, f"{where}: no station timestamp in the input; "
                                     f"column {self.time_column!r} left out"))
            else:
                seconds = (frame.station_time - self.epoch).total_seconds()
                values[self.time_column] = seconds / self.time_factor
                origin[self.time_column] = "station time"
        return BeaconRecord(frame.index, frame.station_time, frame.station, values, origin), notes


def _shown(value: Any) -> str:
    """A decoder's value for a message, bounded (an integer too long for ``repr`` included)."""
    if isinstance(value, int) and not isinstance(value, bool) and value.bit_length() > 64:
        return f"an integer of {value.bit_length()} bits"
    text = repr(value)
    return text if len(text) <= 80 else text[:80] + "..."


def _number(value: Any) -> float | None:
    """A decoder's value as a float (a flag is 0 or 1); None for text or a non-finite number."""
    if isinstance(value, bool):
        return float(value)
    if isinstance(value, int | float):
        try:
            number = float(value)
        except OverflowError:  # an integer beyond any float
            return None
        return number if math.isfinite(number) else None
    return None
