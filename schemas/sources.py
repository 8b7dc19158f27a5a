"""The ``telemetry.sources`` section: where a mission's telemetry comes from besides its bus.

Today one source: beacons received by SatNOGS stations and decoded on the ground with the
SatNOGS community's decoders (``pipeline beacons decode``). The section maps each decoder field
to one of the mission's telemetry columns, so a mislabelled or duplicated decoder field is
renamed here, in YAML, never in code::

    telemetry:
      columns:
        BATT_V: {quantity: voltage, unit: V, feeds: battery_voltage}
        ...
      sources:
        satnogs:
          decoder: Cpsat                       # a class of satnogsdecoders.decoder
          fields:                              # decoder field -> telemetry column
            m02_v_battery_voltage: BATT_V
            m05_battery_output_voltage: BATT_V # another beacon type, the same column

Time comes from a decoder field mapped to the ``time`` column, or, with ``telemetry.clock``
declaring ``source: station``, from the time the station received the frame (the ingest writes
it in the clock's count). The decoder's name and its fields are checked when frames are decoded
(the decoders are an optional ground extra; the schema does not import them); the columns are
checked here.
"""

from __future__ import annotations

import difflib
import re
from typing import Annotated, Any

from pydantic import AfterValidator, Field, ValidationInfo
from pydantic_core import PydanticCustomError

from schemas.specs import Frozen

_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


class SatnogsSource(Frozen):
    """Beacon frames decoded by a ``satnogs-decoders`` decoder, mapped to telemetry columns.

    Attributes:
        decoder: The decoder's class name in ``satnogsdecoders.decoder`` (e.g. ``Cpsat``,
            ``Erminaz2``); ``pipeline beacons decode --decoder`` may give it instead.
        fields: Decoder field (as its ``get_fields`` names it) -> telemetry column. Several
            fields may feed one column (beacon types that carry the same value under other
            names); a frame carrying two of them with different values is refused.
        norad_id: The satellite's NORAD catalogue number; frames of an export that name
            another satellite are refused.
    """

    decoder: str | None = None
    fields: dict[str, str] = Field(min_length=1)
    norad_id: int | None = Field(default=None, ge=1)

    def columns(self) -> list[str]:
        """The telemetry columns its fields fill, in the order first mapped."""
        return list(dict.fromkeys(self.fields.values()))


class Sources(Frozen):
    """Telemetry sources other than the bus computer's own records.

    Attributes:
        satnogs: Beacons received by SatNOGS stations (``pipeline beacons decode``).
    """

    satnogs: SatnogsSource | None = None


def _problems(source: SatnogsSource, columns: dict[str, Any], clock: Any) -> list[tuple[str, str]]:
    problems: list[tuple[str, str]] = []
    known = list(columns)
    if source.decoder is not None and not _NAME.match(source.decoder):
        problems.append(("satnogs.decoder", f"expected a decoder class name like 'Cpsat', got "
                                            f"{source.decoder!r}"))
    station = getattr(clock, "source", None) == "station"
    for field, column in source.fields.items():
        where = f"satnogs.fields.{field}"
        if not _NAME.match(field):
            problems.append((where, f"expected a decoder field name (letters, digits, _), got "
                                    f"{field!r}"))
        if column not in columns:
            close = difflib.get_close_matches(column, known, n=1, cutoff=0.6)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            problems.append((where, f"no telemetry column {column!r}{hint}; telemetry.columns "
                                    f"has {sorted(known)}"))
        elif station and getattr(columns[column], "feeds", None) == "time":
            problems.append((where, f"column {column!r} is the time column, which telemetry.clock "
                                    "takes from the receiving station (source: station); map no "
                                    "decoder field to it, or declare source: onboard"))
    return problems


def _check(sources: Sources, info: ValidationInfo) -> Sources:
    columns = info.data.get("columns")
    if sources.satnogs is None or not isinstance(columns, dict):
        return sources  # the columns failed on their own: they are reported already
    problems = _problems(sources.satnogs, columns, info.data.get("clock"))
    if problems:
        text = "; ".join(f"{path}: {msg}" for path, msg in problems)
        raise PydanticCustomError("mission", text, {"problems": problems})
    return sources


#: The ``sources`` field of the telemetry section, checked against the section's columns
#: (declare it after ``columns``).
SourcesField = Annotated[Sources, AfterValidator(_check)]
