"""Unit spellings onboard: a record's ``units`` header looked up, never parsed.

The ground resolves, with unyt, each telemetry column's accepted spellings of its unit and
their factors to the declared unit (``TranslatorColumn.unit_spellings``, in the bundle). The
flight side only looks them up, so it stays free of unyt.
"""

from __future__ import annotations

from collections.abc import Mapping

from flight_bundle.records import HeaderUnits, RefusedRecordError
from flight_bundle.translator import UNITS_KEY
from schemas.telemetry import TranslatorConfig


def norm_unit(unit: object) -> str:
    """A unit spelling without blanks, ``^`` written ``**`` (as the translator compares)."""
    return "".join(str(unit).split()).replace("^", "**")


class UnitBook:
    """The unit spellings a bundle accepts per column, resolved on the ground with unyt.

    :meth:`apply` rewrites a record's ``units`` header to each column's declared unit and
    scales the values written in another accepted spelling (``[RPM]``, ``[rad/s]`` for an
    ``rpm`` column); a spelling the bundle does not list is left for the translator to refuse.
    The onboard side never parses a unit.
    """

    def __init__(self, config: TranslatorConfig):
        # raw counts and codes have no unit of their own: the translator checks their header
        cooked = [c for c in config.columns if not c.raw]
        self._declared = {c.column: c.unit for c in cooked}
        self._spellings: dict[str, dict[str, float]] = {}
        for col in cooked:
            table = {norm_unit(s): float(f) for s, f in col.unit_spellings.items()}
            table[norm_unit(col.unit)] = 1.0
            self._spellings[col.column] = table
        self._dimensioned = tuple(
            c.column for c in cooked if norm_unit(c.unit) not in ("", "dimensionless")
        )
        self._last: tuple[object, tuple] | None = None

    def accepted(self, column: str) -> list[str]:
        return sorted(self._spellings.get(column, {}))

    def _resolve(self, units: Mapping) -> tuple[dict | None, dict[str, float], list[str]]:
        """(resolved header or None if unchanged, {column: factor != 1}, missing units)."""
        resolved: dict[str, object] | None = None
        factors: dict[str, float] = {}
        for column, said in units.items():
            declared = self._declared.get(column)
            if said == declared or declared is None or not isinstance(said, str):
                continue
            factor = self._spellings[column].get(norm_unit(said))
            if factor is not None:
                resolved = dict(units) if resolved is None else resolved
                resolved[column] = declared
                if factor != 1.0:
                    factors[column] = factor
        missing = []
        if isinstance(units, HeaderUnits):
            missing = [c for c in self._dimensioned if c not in units]
        return resolved, factors, missing

    def apply(self, record: Mapping[str, object]) -> Mapping[str, object]:
        """The record with its units resolved (the same object when nothing changes).

        Raises:
            RefusedRecordError: a CSV header gave no unit for a dimensioned column of the record.
        """
        units = record.get(UNITS_KEY)
        if not isinstance(units, Mapping):
            return record
        last = self._last
        # every row of a CSV file shares its header; JSON records repeat an equal one
        if last is not None and (last[0] is units or (
                type(last[0]) is type(units) and last[0] == units)):
            resolved, factors, missing = last[1]
        else:
            resolved, factors, missing = self._resolve(units)
            self._last = (units if type(units) is HeaderUnits else dict(units),
                          (resolved, factors, missing))
        if missing:
            absent = [c for c in missing if c in record]
            if absent:
                raise RefusedRecordError(
                    "unit_missing",
                    "telemetry: the CSV header gives no unit for "
                    + ", ".join(f"{c!r} (expected [{self._declared[c]}])" for c in absent)
                    + "; the unit must be known, never assumed",
                )
        if resolved is None and not factors:
            return record
        out = dict(record)
        if resolved is not None:
            out[UNITS_KEY] = resolved
        for column, factor in factors.items():
            if column in out:
                try:
                    out[column] = float(out[column]) * factor  # type: ignore[arg-type]
                except (TypeError, ValueError, OverflowError):
                    continue  # the translator refuses the value by name
        return out

