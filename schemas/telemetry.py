"""Telemetry signals and the onboard translator config.

A mission's telemetry map names, for each telemetry column, the signal it carries. Signals are
the translator's inputs (raw measurements the bus computer reports); observation features are
derived from them as onboard software would. This module is unit-free: by the time a bundle is
built every column's unit has been checked with unyt and resolved into an SI factor.
"""

from __future__ import annotations

import re

from pydantic import Field, SerializationInfo, SerializerFunctionWrapHandler, model_serializer

from schemas.specs import Frozen

#: Signal name (without index) -> (dimension, number of components or 0 for "one per wheel").
SIGNALS: dict[str, tuple[str, int]] = {
    "time": ("time", 1),
    "attitude_rpy": ("angle", 3),
    "sigma_BN": ("dimensionless", 3),
    "omega_BN_B": ("angular_velocity", 3),
    "r_BN_N": ("length", 3),
    "v_BN_N": ("velocity", 3),
    "wheel_speed": ("angular_velocity", 0),
    "battery_voltage": ("voltage", 1),
    "battery_current": ("current", 1),
    "battery_current_direction": ("dimensionless", 1),
    "battery_charge": ("energy", 1),
    "sun_B": ("dimensionless", 3),
    "eclipse": ("dimensionless", 1),
}

_SIGNAL = re.compile(r"^([A-Za-z_]+)(?:\[(\d+)\])?$")


def parse_signal(text: str, n_wheels: int) -> tuple[str, int | None]:
    """Split ``"wheel_speed[2]"`` into ``("wheel_speed", 2)`` and check it exists.

    Raises:
        ValueError: unknown signal, missing or out-of-range index.
    """
    match = _SIGNAL.match(text.strip())
    if match is None or match.group(1) not in SIGNALS:
        import difflib

        base = match.group(1) if match else text
        close = difflib.get_close_matches(base, list(SIGNALS), n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise ValueError(f"unknown telemetry signal {text!r}{hint}; known: {sorted(SIGNALS)}")
    name, index = match.group(1), match.group(2)
    count = SIGNALS[name][1] or n_wheels
    if count == 1:
        if index is not None:
            raise ValueError(f"signal {name!r} is a scalar; write it without an index")
        return name, None
    if index is None:
        raise ValueError(f"signal {name!r} has {count} components; write e.g. {name}[0]")
    if int(index) >= count:
        raise ValueError(f"signal {text!r}: index out of range, {name} has {count} components")
    return name, int(index)


def signal_dimension(name: str) -> str:
    return SIGNALS[name][0]


class TranslatorColumn(Frozen):
    """One telemetry column as the onboard translator reads it.

    Attributes:
        column: The column name in the telemetry record.
        signal: The signal it carries, e.g. ``wheel_speed[1]``.
        unit: The unit the column is written in (for messages).
        si_factor: Multiply the column's value by this to get SI.
        valid_min: [SI] Lowest plausible value; below it the record is refused.
        valid_max: [SI] Highest plausible value; above it the record is refused.
        unit_spellings: Other spellings of units a record may give for this column, each
            with the factor that converts a value in it to ``unit`` (resolved with unyt when
            the bundle is built; onboard they are looked up, never parsed).
    """

    column: str
    signal: str
    unit: str
    si_factor: float
    valid_min: float | None = None
    valid_max: float | None = None
    unit_spellings: dict[str, float] = {}

    @model_serializer(mode="wrap")
    def _omit_no_spellings(
        self, handler: SerializerFunctionWrapHandler, info: SerializationInfo
    ) -> dict:
        # a column without spellings serialises as before they existed (packet layout ids)
        data = handler(self)
        if not self.unit_spellings:
            data.pop("unit_spellings", None)
        return data


class TranslatorConfig(Frozen):
    """Everything the onboard translator needs, resolved on the ground when the bundle is built.

    Attributes:
        columns: One entry per telemetry column, matched by name, never by position.
        n_wheels: Number of reaction wheels.
        wheel_max_speed_rad_s: [rad/s] Per wheel, the speed at which the fraction is 1.
        battery_capacity_J: [J] Battery capacity.
        battery_soc: State-of-charge grid of the open-circuit voltage curve.
        battery_ocv_V: [V] Open-circuit voltage at each state of charge.
        battery_internal_resistance_ohm: [ohm] Series resistance used to correct the voltage.
    """

    columns: tuple[TranslatorColumn, ...]
    n_wheels: int = Field(ge=1)
    wheel_max_speed_rad_s: tuple[float, ...]
    battery_capacity_J: float = Field(gt=0)
    battery_soc: tuple[float, ...]
    battery_ocv_V: tuple[float, ...]
    battery_internal_resistance_ohm: float = Field(ge=0)

    def without_spellings(self) -> TranslatorConfig:
        """The config without unit spellings (what a downlink layout needs of it)."""
        return self.model_copy(update={"columns": tuple(
            c.model_copy(update={"unit_spellings": {}}) for c in self.columns)})
