"""The ``telemetry:`` section of the mission file: columns, their conversions, and their
resolution into the onboard translator's plain numbers.

A column names what it carries (``feeds``: a translator signal, ``housekeeping`` or
``validity``), its quantity and unit, and how the bus computer wrote it: an integer decoding
(``int16``, ``uint8``, ``int12`` for the sign extension of a 12-bit field), a ``scale`` and
``offset`` from raw counts to the unit, affine units (``degC``), state mappings (a current
direction, a three-state eclipse flag, a validity flag), a signed current, and how old its
latest value may be (``max_age``) when a record lacks it. The section also declares the
attitude quaternion's convention, the sensor mountings and the spacecraft clock.

:mod:`schemas.telemetry_resolution` checks it mission-wide (``pipeline check``) and resolves it
on the ground (unyt for units, the leap-second table, the TEME rotation at the mission epoch)
into a unit-free :class:`~schemas.telemetry.TranslatorConfig`.
"""

from __future__ import annotations

import re
from datetime import UTC, datetime
from typing import Literal

import numpy as np
from pydantic import Field, field_validator, model_validator
from pydantic_core import PydanticCustomError

from schemas.errors import UnitError
from schemas.quantity import DIMENSIONS, Q, parse_quantity, unit_affine
from schemas.sources import Sources, SourcesField
from schemas.specs import Frozen
from schemas.telemetry import (
    STATE_VALUES,
)

#: ``int16``, ``uint8``, ``int12``: a two's-complement or unsigned field of N bits.
DECODE = re.compile(r"^(u?)int(\d+)$")
QUATERNION_ORDERS = ("scalar_first", "scalar_last", "vector_only")
FRAMES = ("J2000", "GCRF", "TEME")
#: Signals a state mapping or threshold may feed (their raw values are codes, not measurements).
MAPPED = tuple(STATE_VALUES)
#: Clock epochs by system when none is declared (GPS time starts 1980-01-06).
GPS_EPOCH = datetime(1980, 1, 6, tzinfo=UTC)
SCALES = {"s": 1.0, "ms": 1e-3, "us": 1e-6}


class Threshold(Frozen):
    """A state read from a raw value by a threshold: ``above`` from ``at`` up, else ``below``."""

    at: float
    above: str
    below: str


class TelemetryColumn(Frozen):
    """One telemetry column of the bus computer's records.

    Attributes:
        quantity: Dimension of what the column carries (``angular_velocity``, ``temperature``...).
        unit: Unit of the (converted) value (``rpm``, ``mV``, ``degC``...), checked against
            ``quantity``.
        feeds: Translator signal it carries (``wheel_speed[0]``, ``quaternion[2]``), or
            ``housekeeping`` (carried to the decision record and the downlink, never to the
            policy), or ``validity`` (a flag voiding the signals in ``voids``).
        valid_range: Plausible range in ``unit`` (after conversion); outside it the record is
            refused.
        decode: Integer decoding of the raw value before scaling (``int16``, ``uint8``,
            ``int12``...): a raw value that is not an integer is refused.
        scale: ``value [unit] = scale * raw + offset`` (after decoding).
        offset: [unit] See ``scale``.
        sign: For ``battery_current``: the current is signed, and ``charging_positive`` or
            ``discharging_positive`` says which way; without it the column is a magnitude and a
            ``battery_current_direction`` column gives the direction.
        states: Raw value -> state, for ``battery_current_direction`` (``charging``,
            ``discharging``), ``eclipse`` (``sunlit``, ``eclipse``, ``unknown``: the signal is
            void) and ``validity`` (``valid``, ``invalid``).
        threshold: A state from a raw threshold instead of ``states``.
        voids: For ``validity``: signals (``sun_B``) or components (``omega_BN_B[1]``) void
            while the flag reads ``invalid``.
        max_age: How old its latest value may be when a record lacks the column (``"90 s"``);
            without it every record must carry the column.
        simulated: For a housekeeping column the twin does not model: the value ``pipeline
            telemetry`` writes (``"20 degC"``).
    """

    quantity: str
    unit: str = ""
    feeds: str
    valid_range: tuple[float, float] | None = None
    decode: str | None = None
    scale: float | None = None
    offset: float | None = None
    sign: Literal["charging_positive", "discharging_positive"] | None = None
    states: dict[int, str] | None = None
    threshold: Threshold | None = None
    voids: tuple[str, ...] = ()
    max_age: Q("time", positive=True) | None = None  # type: ignore[valid-type]
    simulated: str | None = None

    @field_validator("quantity")
    @classmethod
    def _known(cls, v: str) -> str:
        if v not in DIMENSIONS:
            import difflib

            close = difflib.get_close_matches(v, list(DIMENSIONS), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ValueError(f"unknown quantity {v!r}{hint}; known: {', '.join(DIMENSIONS)}")
        return v

    @field_validator("decode")
    @classmethod
    def _decode(cls, v: str | None) -> str | None:
        if v is None:
            return v
        match = DECODE.match(v.strip())
        if match is None or not 2 <= int(match.group(2)) <= 32:
            raise ValueError(
                f"unknown integer decoding {v!r}; expected int8, int16, int32, uint8, uint16, "
                "uint32, or intN / uintN for an N-bit field (2 <= N <= 32; intN sign-extends)"
            )
        return v.strip()

    @model_validator(mode="after")
    def _consistent(self) -> TelemetryColumn:  # noqa: C901 - one flat list of column checks
        try:
            if not (self.quantity == "time" and not self.unit):  # a clock's counter: its scale
                unit_affine(self.unit, self.quantity)
        except UnitError as exc:
            raise PydanticCustomError(
                "telemetry_unit",
                f"unit {self.unit!r} is incompatible with quantity {self.quantity!r}: {exc}",
            ) from exc
        if self.valid_range is not None and self.valid_range[0] > self.valid_range[1]:
            raise ValueError(f"valid_range low > high: {list(self.valid_range)}")
        base = self.feeds.split("[")[0].strip()
        mapped = self.states is not None or self.threshold is not None
        if mapped and base not in MAPPED:
            raise ValueError(
                f"states or threshold map raw codes to states, for {', '.join(MAPPED)}; "
                f"this column feeds {self.feeds!r}"
            )
        if mapped and (self.scale is not None or self.offset is not None or self.decode is not None):
            raise ValueError(
                "a scale, offset or integer decoding applies to a numeric measurement, but this "
                f"column's raw values are state codes ({self.feeds}); map the codes with states "
                "or threshold only"
            )
        if self.states is not None and self.threshold is not None:
            raise ValueError("give states or threshold, not both")
        names = STATE_VALUES.get(base, {})
        given = list((self.states or {}).values())
        if self.threshold is not None:
            given += [self.threshold.above, self.threshold.below]
        for state in given:
            if state not in names:
                raise ValueError(f"unknown state {state!r} for {base}; expected one of {list(names)}")
        if base == "validity" and not self.voids:
            raise ValueError("a validity flag needs voids: the signals it voids, e.g. [sun_B]")
        if self.voids and base != "validity":
            raise ValueError("voids belongs to a column that feeds validity")
        if self.sign is not None and base != "battery_current":
            raise ValueError(f"sign belongs to a battery_current column, not {self.feeds!r}")
        if self.simulated is not None:
            if base != "housekeeping":
                raise ValueError("simulated is for a housekeeping column the twin does not model")
            try:
                parse_quantity(self.simulated, self.quantity)
            except UnitError as exc:
                raise ValueError(f"simulated: {exc}") from exc
        return self

    @property
    def raw_affine(self) -> tuple[float, float]:
        """``(scale, offset)`` from the (decoded) raw value to ``unit``."""
        return (1.0 if self.scale is None else self.scale, 0.0 if self.offset is None else self.offset)


class QuaternionConvention(Frozen):
    """How the ADCS writes its attitude quaternion: declared, never assumed.

    Attributes:
        order: ``scalar_first`` (w, x, y, z), ``scalar_last`` (x, y, z, w) or ``vector_only``
            (x, y, z; the scalar rebuilt as ``sqrt(1 - |v|^2)``, non-negative).
        product: ``hamilton`` (``i j = k``) or ``jpl`` (``i j = -k``, Shuster's convention).
        direction: ``body_to_reference`` (its rotation takes body-frame components to
            reference-frame components) or ``reference_to_body``.
        frame: The reference frame: ``J2000``, ``GCRF`` or ``TEME`` (rotated to the twin's
            inertial frame at the mission epoch).
        norm_tolerance: Largest ``| |q| - 1 |`` accepted; beyond it (or all zero: the
            estimator is off) the record is refused.
    """

    order: str
    product: Literal["hamilton", "jpl"]
    direction: Literal["body_to_reference", "reference_to_body"]
    frame: Literal["J2000", "GCRF", "TEME"]
    norm_tolerance: float = Field(default=0.05, gt=0, lt=1)


class Attitude(Frozen):
    """The ``telemetry.attitude`` section."""

    quaternion: QuaternionConvention


class Rotation(Frozen):
    """A sensor's mounting: the rotation [B S] from its frame to the body frame.

    Attributes:
        axes: The body axis each sensor axis (x, y, z) points along: ``["+y", "-x", "+z"]``.
        dcm: Or the rows of [B S] (``v_B = [B S] v_S``), orthonormal with determinant +1.
    """

    axes: tuple[str, str, str] | None = None
    dcm: tuple[tuple[float, float, float], tuple[float, float, float], tuple[float, float, float]] | None = None

    @model_validator(mode="after")
    def _one(self) -> Rotation:
        if (self.axes is None) == (self.dcm is None):
            raise ValueError('give axes (e.g. ["+y", "-x", "+z"]) or dcm, one of them')
        if self.axes is not None:
            for a in self.axes:
                if re.fullmatch(r"[+-][xyz]", a.strip()) is None:
                    raise ValueError(f"axis {a!r}: expected +x, -x, +y, -y, +z or -z")
        m = self.matrix
        if not np.allclose(m @ m.T, np.eye(3), atol=1e-6) or np.linalg.det(m) < 0:
            raise ValueError("the mounting is not a rotation (orthonormal, determinant +1)")
        return self

    @property
    def matrix(self) -> np.ndarray:
        """[B S]."""
        if self.dcm is not None:
            return np.array(self.dcm, dtype=float)
        m = np.zeros((3, 3))
        for j, a in enumerate(self.axes or ()):
            a = a.strip()
            m["xyz".index(a[1]), j] = 1.0 if a[0] == "+" else -1.0
        return m


class Mounting(Frozen):
    """Sensor mountings, each sensor frame -> body frame (identity when not given).

    Attributes:
        gyro: Rotates ``omega_BN_B``.
        sun_sensor: Rotates ``sun_B``.
        magnetometer: Rotates ``B_B``.
        wheels: n x n matrix from the reported wheel channels to the mission's wheels (a
            permutation with signs, for a wheel whose positive spin is the other way).
    """

    gyro: Rotation | None = None
    sun_sensor: Rotation | None = None
    magnetometer: Rotation | None = None
    wheels: tuple[tuple[float, ...], ...] | None = None


class Clock(Frozen):
    """The spacecraft clock the ``time`` column counts.

    Attributes:
        system: ``utc`` (Unix-like, no leap seconds counted), ``tai``, ``gps`` or ``uptime``
            (seconds since boot, restarting at a reboot).
        epoch: The counter's zero (ISO 8601, in the clock's own time scale); defaults: GPS
            1980-01-06 for ``gps``, the mission epoch (the first boot) for ``uptime``.
        scale: The counter's unit: ``s``, ``ms`` or ``us``.
        source: ``onboard``, or ``station`` when beacons are stamped with the receiving
            ground station's UTC time instead (then ``system`` is ``utc``).
    """

    system: Literal["utc", "tai", "gps", "uptime"]
    epoch: datetime | None = None
    scale: Literal["s", "ms", "us"] = "s"
    source: Literal["onboard", "station"] = "onboard"

    @field_validator("epoch")
    @classmethod
    def _utc(cls, v: datetime | None) -> datetime | None:
        return v if v is None or v.tzinfo is not None else v.replace(tzinfo=UTC)

    @model_validator(mode="after")
    def _needs_epoch(self) -> Clock:
        if self.system in ("utc", "tai") and self.epoch is None:
            raise ValueError(f'a {self.system} clock needs its epoch, e.g. epoch: "2000-01-01T00:00:00Z"')
        if self.source == "station" and self.system != "utc":
            raise ValueError("a station's reception time is UTC: system: utc")
        return self


class Telemetry(Frozen):
    """The telemetry map: column name -> quantity, unit, conversion and the signal it feeds.

    Attributes:
        columns: One entry per column the bus computer reports.
        attitude: The attitude quaternion's convention (needed when columns feed ``quaternion``).
        mounting: Sensor mountings (identity by default).
        clock: The clock of the ``time`` column (None: the column is mission time).
        sources: Other sources of these columns (SatNOGS beacons), :mod:`schemas.sources`.
    """

    columns: dict[str, TelemetryColumn]
    attitude: Attitude | None = None
    mounting: Mounting = Mounting()
    clock: Clock | None = None
    sources: SourcesField = Sources()
