"""The onboard telemetry translator: named columns in, the policy's observation out.

A telemetry record is a mapping of column name -> value (a dict, a CSV row, a JSON object).
Columns are matched by name, never by position. Each column is converted to SI with the factor
resolved (and checked with unyt) when the bundle was built, and checked against its valid
range; the observation features are then derived from the signals as onboard software would,
by :class:`flight_bundle.derivation.Derivation` (attitude, battery charge, wheel fractions,
orbit phase; each component divided by its scale).

Anything wrong (a missing or renamed column, a unit header that disagrees, a value out of
range or not finite) raises a :class:`TelemetryError` that lists every problem; it never
guesses. The derivation's functions are importable from here too, as before the split.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from flight_bundle.conversions import (
    Clock,
    ColumnError,
    Decoding,
    map_state,
    quaternion_problem,
    state_table,
)
from flight_bundle.derivation import (  # noqa: F401 - re-exported: importers predate the split
    FEATURE_OPTIONS,
    FEATURES,
    Derivation,
    dcm_from_mrp_columns,
    dcm_from_rpy,
    dcm_from_rpy_columns,
    feature_sources,
    mrp_from_rpy_columns,
    orbit_phase_columns,
    rpy_from_dcm,
    short_mrp_columns,
)
from schemas.errors import TelemetryError
from schemas.specs import ObservationSpec
from schemas.telemetry import SIGNALS, TranslatorColumn, TranslatorConfig

#: Key of the optional units header inside a record: {column: unit}.
UNITS_KEY = "units"
#: Units header entries a raw-count column may carry (normalised): none of its own.
RAW_UNITS = frozenset(("", "1", "dimensionless", "count", "counts"))
#: How far (as a fraction of the curve's span) the corrected OCV may fall outside the curve
#: before the record is refused rather than clipped to empty or full.
OCV_MARGIN = 0.05


@dataclass(frozen=True)
class Translation:
    """One translated record.

    Attributes:
        time_s: [s] The record's time (its ``time`` column), or None without one.
        observation: The policy input, in the observation spec's order.
        telemetry: Every column the record carries, in its declared unit (after integer
            decoding, scale and offset; a state column's raw code), housekeeping included.
        signals: [SI] Every signal the columns carry (sensor frames; held values included).
        notes: What the record should say about itself (an uptime reset).
    """

    time_s: float | None
    observation: np.ndarray
    telemetry: dict[str, float]
    signals: dict[str, np.ndarray]
    notes: tuple[str, ...] = ()


#: Unit strings already normalised: records repeat the same few, every cycle.
_NORMALISED: dict[str, str] = {}


def _norm_unit(unit: object) -> str:
    """A unit string without spaces and with ``**`` for powers (cached for strings)."""
    if not isinstance(unit, str):
        return "".join(str(unit).split()).replace("^", "**")
    hit = _NORMALISED.get(unit)
    if hit is None:
        if len(_NORMALISED) >= 1024:  # a hostile stream of unit strings must not grow it
            _NORMALISED.clear()
        hit = _NORMALISED[unit] = "".join(unit.split()).replace("^", "**")
    return hit




@dataclass(frozen=True)
class _Plan:
    """One column as the cycle reads it: the bundle's numbers, looked up once."""

    col: TranslatorColumn
    kind: str  # "signal", "housekeeping", "validity" or "time"
    decode: Decoding | None
    affine: bool  # a scale or offset to apply
    states: dict[float, float | None] | None  # a mapped column's code -> value
    needed: bool  # the policy's observation reads its signal
    # the plain path's numbers: a number in the column's unit times a factor, range-checked
    column: str = ""
    plain: bool = False
    factor: float = 1.0
    vmin: float = -math.inf
    vmax: float = math.inf
    base: str = ""
    index: int = 0
    count: int = 0
    max_age: bool = False
    unit: str = ""
    norm_unit: str = ""


class Translator:
    """Turns telemetry records into the policy's observation vector.

    Stateful across records: it keeps the latest value of each column that may be absent
    (``max_age``) with its time, and the clock's boot time (uptime resets).

    Args:
        config: The translator config from the bundle (columns, SI factors, ranges, battery).
        spec: The observation spec the policy was trained on.

    Raises:
        TelemetryError: the config cannot produce a feature of the spec (a bundle defect).
    """

    def __init__(self, config: TranslatorConfig, spec: ObservationSpec):
        self.config = config
        self.spec = spec
        self._columns = config.columns
        self._units = {col.column: _norm_unit(col.unit) for col in config.columns}
        self._slots: dict[str, tuple[str, int, int]] = {}  # signal -> (name, index, components)
        for col in config.columns:
            if col.carried:
                continue
            name, _, rest = col.signal.partition("[")
            count = SIGNALS[name][1] or config.n_wheels
            self._slots[col.signal] = (name, int(rest[:-1]) if rest else 0, count)
        self._have = {c.signal.split("[")[0] for c in config.columns if not c.carried}
        self.derivation = Derivation(config, spec)
        self._have_features = {feature for feature, _ in self.derivation.features}
        for feature in self._have_features:
            self._check_feature(feature)
        self._ocv = self.derivation._ocv
        self._needed = {sig for f in self._have_features for sig in self.derivation.sources.get(f, ())}
        if self.derivation.battery_source == "battery_voltage" and not self.derivation._current_sign:
            self._needed.add("battery_current_direction")
        self._plans = tuple(self._plan(col) for col in config.columns)
        self._by_column = {p.column: p for p in self._plans}
        # what the cycle's loop reads of each plan first, unpacked once per column
        self._rows = tuple((p, p.column, p.plain, p.factor, p.vmin, p.vmax, p.unit, p.norm_unit)
                           for p in self._plans)
        self._quaternion = config.quaternion if "quaternion" in self._needed else None
        self._by_voltage = self.derivation.battery_source == "battery_voltage"
        self.clock = Clock(config.clock, next(
            (c.column for c in config.columns if c.signal == "time"), "time"))
        #: column -> (value as carried, SI value, mission time [s]) of the latest good value
        self.held: dict[str, tuple[float, float, float]] = {}

    def _plan(self, col: TranslatorColumn) -> _Plan:
        base = col.signal.split("[")[0]
        kind = col.signal if col.carried else ("time" if base == "time" else "signal")
        mapped = bool(col.states) or col.threshold is not None
        name, index, count = self._slots.get(col.signal, ("", 0, 0))
        return _Plan(
            col=col, kind=kind, decode=Decoding.of(col.decode),
            affine=col.scale != 1.0 or col.offset != 0.0,
            states=state_table(col) if mapped else None,
            needed=base in self._needed,
            column=col.column,
            plain=kind in ("signal", "time", "housekeeping") and not col.raw
            and not col.si_offset and col.signal != "gps_week",
            factor=col.si_factor,
            vmin=-math.inf if col.valid_min is None else col.valid_min,
            vmax=math.inf if col.valid_max is None else col.valid_max,
            base=name, index=index, count=count, max_age=col.max_age_s is not None,
            unit=col.unit, norm_unit=_norm_unit(col.unit),
        )

    def _check_feature(self, feature: str) -> None:
        if feature not in FEATURES:
            raise TelemetryError(
                f"translator: feature {feature!r}: the onboard translator cannot derive it; "
                f"derivable: {sorted(FEATURES)}"
            )
        if feature not in self.derivation.sources:
            need = " or ".join("+".join(o) for o in FEATURE_OPTIONS.get(feature, [(feature,)]))
            raise TelemetryError(f"translator: feature {feature!r} needs telemetry for {need}")

    # -- per record -------------------------------------------------------------------------

    def translate(self, record: Mapping[str, Any]) -> Translation:
        """Translate one record (a mapping of column -> value, optional ``units`` header).

        A column the record lacks is taken from the latest value within its ``max_age``;
        a signal the policy needs that is stale, missing or void refuses the record.

        Raises:
            TelemetryError: every problem with the record, by column name.
        """
        if not isinstance(record, Mapping):
            raise TelemetryError(
                f"telemetry: expected a record of named columns, got {type(record).__name__}; "
                "columns are matched by name, never by position"
            )
        units = record.get(UNITS_KEY)
        if units is not None and not isinstance(units, Mapping):
            raise TelemetryError(
                f"telemetry: the {UNITS_KEY!r} header must map column -> unit, got {units!r}"
            )
        problems: list[str] = []
        telemetry: dict[str, float] = {}
        # each signal's components as floats while the columns are read (NaN: not carried),
        # one array per signal after the loop: an item set on a small array costs more
        parts: dict[str, list[float]] = {}
        missing: list[_Plan] = []
        received: list[tuple[_Plan, float, float]] = []
        voids: dict[str, str] = {}  # signal or component -> why it is void
        counter: float | None = None
        week: float | None = None
        isfinite = math.isfinite
        for plan, name, plain, factor, vmin, vmax, unit, norm_unit in self._rows:
            if name not in record:
                missing.append(plan)
                continue
            raw = record[name]
            if plain:  # the common column: a number in its unit, in range (no call)
                try:
                    value = float(raw)
                except (TypeError, ValueError, OverflowError):
                    value = math.nan
                si = value * factor
                said = None if units is None else units.get(name)
                if isfinite(si) and vmin <= si <= vmax and (
                        said is None or said == unit or _norm_unit(said) == norm_unit):
                    telemetry[name] = value
                    kind = plan.kind
                    if kind == "time":
                        counter = si
                    elif kind != "housekeeping":
                        if plan.max_age:
                            received.append((plan, value, si))
                        comps = parts.get(plan.base)
                        if comps is None:
                            comps = parts[plan.base] = [math.nan] * plan.count
                        comps[plan.index] = si
                    continue
            col = plan.col
            try:
                value, si = self._convert(plan, raw, units)
            except ColumnError as exc:
                problems.append(f"column {name!r} ({col.signal}): {exc}")
                continue
            telemetry[name] = value
            if plan.kind == "validity":
                if si == 0.0:
                    for target in col.voids:
                        voids[target] = f"voided by the flag {name!r}"
                continue
            if plan.kind == "housekeeping":
                continue
            if si is None:  # a state "unknown": the signal is void for this record
                voids[col.signal] = f"column {name!r} reads {raw!r} (unknown)"
                continue
            if plan.kind == "time":
                counter = si
                continue
            if col.signal == "gps_week":
                week = si
                continue
            if plan.max_age:
                received.append((plan, value, si))
            comps = parts.get(plan.base)
            if comps is None:
                comps = parts[plan.base] = [math.nan] * plan.count
            comps[plan.index] = si
        signals = {name: np.array(comps) for name, comps in parts.items()}
        notes: list[str] = []
        time_s: float | None = None
        bad_values = bool(problems)  # a record with a bad value lends no value to later ones
        if counter is not None and not problems:
            time_s, note = self.clock.mission_time(counter, week)
            if note is not None:
                notes.append(note)
            signals["time"] = np.array([time_s])
        if missing:
            self._fill_missing(missing, record, time_s, signals, problems)
        if time_s is not None and not bad_values:
            for plan, value, si in received:
                self.held[plan.column] = (value, si, time_s)
        if voids:
            self._void(voids, signals, problems)
        if problems:
            raise TelemetryError("telemetry: " + "; ".join(problems))
        if self._quaternion is not None:
            self._check_quaternion(signals)
        if self._by_voltage:
            self._check_battery(signals)
        observation = self.derivation.observation(signals)
        if not all(map(math.isfinite, observation.tolist())):
            bad = [n for n, v in zip(self.spec.names, observation, strict=True) if not np.isfinite(v)]
            hint = ("; r_BN_N and v_BN_N are parallel: no orbit plane"
                    if any(n.startswith("orbit_phase") for n in bad) else "")
            raise TelemetryError(f"telemetry: derived observation {bad} is not finite{hint}")
        return Translation(
            time_s=time_s,
            observation=observation,
            telemetry=telemetry,
            signals=signals,
            notes=tuple(notes),
        )

    def _convert(self, plan: _Plan, raw: object, units: Mapping | None) -> tuple[float, float | None]:
        """(value as carried, SI value; None for an ``unknown`` state) of one column.

        Raises:
            ColumnError: the value is not a number, not an integer for its decoding, not a
                declared state, not finite, in another unit, or out of its valid range.
        """
        col = plan.col
        try:
            value = float(raw)  # type: ignore[arg-type]
        except (TypeError, ValueError, OverflowError):
            what = (f"scale {col.scale:g} and offset {col.offset:g} apply to a number"
                    if plan.affine else f"expected a number in {col.unit or 'dimensionless'}")
            raise ColumnError(f"{what}, got {raw!r}") from None
        if not math.isfinite(value):
            raise ColumnError(f"value {raw!r} is not finite")
        if plan.states is not None:
            return value, map_state(col, plan.states, value)
        if plan.decode is not None:
            value = plan.decode(value)
        if plan.affine:
            value = col.scale * value + col.offset
        if units is not None and col.column in units:
            said = _norm_unit(units[col.column])
            if col.raw:
                if said not in RAW_UNITS:
                    raise ColumnError(
                        f"the record says its unit is {units[col.column]!r}, but the column "
                        f"carries raw counts or codes (converted to {col.unit or 'dimensionless'} "
                        "by the bundle); give it no unit"
                    )
            elif said != self._units[col.column]:
                raise ColumnError(
                    f"the record says its unit is {units[col.column]!r}, the bundle expects "
                    f"{col.unit or 'dimensionless'!r}; fix the bus computer's units or rebuild "
                    "the bundle's telemetry map"
                )
        si = value * col.si_factor + col.si_offset
        if (col.valid_min is not None and si < col.valid_min) or (
            col.valid_max is not None and si > col.valid_max
        ):
            lo = "-inf" if col.valid_min is None else f"{(col.valid_min - col.si_offset) / col.si_factor:g}"
            hi = "inf" if col.valid_max is None else f"{(col.valid_max - col.si_offset) / col.si_factor:g}"
            raise ColumnError(
                f"{value:g} {col.unit} is outside the valid range [{lo}, {hi}] {col.unit} "
                "(wrong unit or a failed sensor?)"
            )
        return value, si

    def carried_value(self, column: str, raw: object) -> float | None:
        """A refused record's column in its declared unit (raw counts decoded and scaled, a
        state code as is), or None when it does not convert: what the decision record carries."""
        plan = self._by_column.get(column)
        if plan is None:
            return None
        try:
            value = float(raw)  # type: ignore[arg-type]
            if not math.isfinite(value):
                return None
            if plan.states is None and plan.decode is not None:
                value = plan.decode(value)
            if plan.states is None and plan.affine:
                value = plan.col.scale * value + plan.col.offset
        except (TypeError, ValueError, OverflowError):  # ColumnError is a ValueError
            return None
        return value

    def _fill_missing(self, missing: list[_Plan], record: Mapping[str, Any], time_s: float | None,
                      signals: dict[str, np.ndarray], problems: list[str]) -> None:
        """Columns the record lacks: the latest value within ``max_age``, else a problem (for a
        column without ``max_age``, or a stale signal the policy needs)."""
        required = [p for p in missing if p.col.max_age_s is None]
        for plan in missing:
            col = plan.col
            if col.max_age_s is None:
                continue
            held = self.held.get(col.column)
            if held is not None and time_s is not None and time_s - held[2] <= col.max_age_s:
                if plan.kind == "signal":
                    self._put(signals, col.signal, held[1])
                continue
            if not plan.needed:
                continue
            if held is None:
                problems.append(f"signal {col.signal} (column {col.column!r}) is missing: no "
                                "value received yet")
            elif time_s is None:
                problems.append(f"signal {col.signal} (column {col.column!r}): its latest value "
                                "cannot be aged without the record's time")
            else:
                problems.append(
                    f"signal {col.signal} (column {col.column!r}) is stale: its latest value is "
                    f"{time_s - held[2]:g} s old, max_age {col.max_age_s:g} s"
                )
        if required:
            known = {c.column for c in self._columns} | {UNITS_KEY}
            unexpected = [k for k in record if k not in known]
            for plan in required:
                col = plan.col
                close = difflib.get_close_matches(col.column, unexpected, n=1, cutoff=0.6)
                hint = f"; the record has {close[0]!r} instead (renamed?)" if close else ""
                problems.append(
                    f"column {col.column!r} ({col.signal}, {col.unit or 'dimensionless'}): "
                    f"missing from the record{hint}"
                )

    def _void(self, voids: dict[str, str], signals: dict[str, np.ndarray], problems: list[str]) -> None:
        """Drop void signals (and their held values); a void signal the policy needs refuses."""
        for target, why in voids.items():
            base = target.split("[")[0]
            for plan in self._plans:
                if plan.col.signal == target or plan.col.signal.split("[")[0] == target:
                    self.held.pop(plan.col.column, None)
            if base in signals:
                if "[" in target:
                    signals[base][self._slots[target][1]] = np.nan
                else:
                    del signals[base]
            if base in self._needed:
                problems.append(f"signal {target} is void: {why}")

    def _put(self, signals: dict[str, np.ndarray], signal: str, si: float) -> None:
        name, index, count = self._slots[signal]
        if name not in signals:
            signals[name] = np.full(count, np.nan)
        signals[name][index] = si

    def _check_quaternion(self, signals: Mapping[str, np.ndarray]) -> None:
        q = self._quaternion
        assert q is not None
        why = quaternion_problem(signals["quaternion"], q.order == "vector_only", q.norm_tolerance)
        if why is not None:
            cols = [p.col.column for p in self._plans if p.col.signal.startswith("quaternion[")]
            raise TelemetryError(f"telemetry: quaternion (columns {cols}): refused, {why}")

    def _check_battery(self, signals: Mapping[str, np.ndarray]) -> None:
        """Refuse a current direction that is neither +1 nor -1 while current flows, and an
        open-circuit voltage outside the battery's curve (a unit error, not an empty battery)."""
        V = float(signals["battery_voltage"][0])
        current = float(signals["battery_current"][0])
        if self.derivation._current_sign:
            direction = self.derivation._current_sign * math.copysign(1.0, current)
        else:
            direction = float(signals["battery_current_direction"][0])
        current = abs(current)
        if current > 0 and abs(abs(direction) - 1.0) > 1e-6:
            raise TelemetryError(
                f"telemetry: battery_current_direction: expected +1 (charging) or -1 "
                f"(discharging) while {current:g} A flows, got {direction:g}"
            )
        ocv = self.derivation.ocv_one(signals)
        lo, hi = self._ocv[0], self._ocv[-1]
        margin = OCV_MARGIN * (hi - lo)
        if ocv < lo - margin or ocv > hi + margin:
            raise TelemetryError(
                f"telemetry: battery: open-circuit voltage {ocv:.3f} V (from {V:.3f} V, "
                f"{current:.3f} A, direction {direction:+g}) is outside the battery's curve "
                f"[{lo:g}, {hi:g}] V; check the voltage and current columns' units"
            )
