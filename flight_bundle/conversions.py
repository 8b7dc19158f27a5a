"""Onboard column conversions: what the ground resolved, applied to one value at a time.

Everything here reads plain numbers from the bundle's :class:`~schemas.telemetry.TranslatorConfig`
(no unit is parsed onboard): integer decoding and sign extension, scale and offset, state codes,
the spacecraft clock with its reboots, and the quaternion -> MRP map. The translator
(:mod:`flight_bundle.translator`) calls them per column; :func:`mrp_from_quaternion_columns`
works over arrays, so the downlink's re-derivation runs the same arithmetic.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np

from schemas.telemetry import STATE_VALUES, ClockConfig, TranslatorColumn

_DECODE = re.compile(r"^(u?)int(\d+)$")
#: [s] One GPS week.
GPS_WEEK_S = 604800.0


class ColumnError(ValueError):
    """A column's value cannot be converted (the message names what was expected)."""


@dataclass(frozen=True)
class Decoding:
    """An N-bit integer field: unsigned, or two's complement (sign extension of bit N-1)."""

    bits: int
    signed: bool

    @classmethod
    def of(cls, text: str) -> Decoding | None:
        match = _DECODE.match(text) if text else None
        if match is None:
            return None
        return cls(bits=int(match.group(2)), signed=not match.group(1))

    @property
    def name(self) -> str:
        return f"{'' if self.signed else 'u'}int{self.bits}"

    def __call__(self, value: float) -> float:
        """The field's integer value of ``value``, read as a signed or unsigned raw count.

        A decoder may hand over a signed count as unsigned (``65535`` for ``-1``) or an
        unsigned one as signed; both are accepted within the field's ``N`` bits.

        Raises:
            ColumnError: ``value`` is not an integer, or does not fit N bits.
        """
        if not float(value).is_integer():
            raise ColumnError(f"integer decoding {self.name} of a float: {value!r} is not an integer")
        n = int(value)
        span = 1 << self.bits
        if not -(span >> 1) <= n < span:
            raise ColumnError(f"{value!r} does not fit the {self.bits}-bit field of {self.name}")
        n &= span - 1  # the bit pattern
        if self.signed and n >= span >> 1:
            n -= span
        return float(n)

    def encode(self, value: float) -> int:
        """The raw count a bus computer that writes the bit pattern unsigned would send
        (the inverse of :meth:`__call__`, for the ground's telemetry writer)."""
        return int(round(value)) & ((1 << self.bits) - 1)


def state_table(col: TranslatorColumn) -> dict[float, float | None]:
    """A mapped column's raw code -> its value onboard (None: ``unknown``, the signal is void)."""
    kind = col.signal.split("[")[0]
    values = STATE_VALUES[kind]
    return {float(code): values[name] for code, name in col.states.items()}


def map_state(col: TranslatorColumn, table: dict[float, float | None], raw: float) -> float | None:
    """The value of a state-coded raw value (``states`` or ``threshold``).

    Raises:
        ColumnError: a code the mapping does not list.
    """
    if col.threshold is not None:
        values = STATE_VALUES[col.signal.split("[")[0]]
        return values[col.above if raw >= col.threshold else col.below]
    try:
        return table[raw]
    except KeyError:
        raise ColumnError(
            f"code {raw:g} is not one of the declared states "
            + "{" + ", ".join(f"{k:g}: {col.states[repr(k)]}" for k in table) + "}"
        ) from None


class Clock:
    """The ``time`` column's counter -> mission time, detecting uptime resets.

    Args:
        config: The resolved clock (None: the column is mission time already).
    """

    def __init__(self, config: ClockConfig | None, column: str = "time"):
        self.config = config
        self.column = column
        self._boot_s = 0.0 if config is None else config.offset_s
        self._last_counter: float | None = None
        self._last_time: float | None = None

    def peek(self, counter_s: float) -> float:
        """[s] Mission time of a counter reading, changing nothing (for a refused record)."""
        if self.config is None:
            return counter_s
        return (self._boot_s if self.config.uptime else self.config.offset_s) + counter_s

    def mission_time(self, counter_s: float, week: float | None = None) -> tuple[float, str | None]:
        """[s] Mission time of a counter reading [s], and a note when the uptime counter reset.

        After a reset (the counter went backwards) mission time continues from the last good
        time plus the new reading: the reboot happened after the last good record, so this is
        the earliest time the record can have.
        """
        if self.config is None:
            return counter_s, None
        if week is not None:
            counter_s += week * GPS_WEEK_S
        note = None
        if self.config.uptime:
            last = self._last_counter
            if last is not None and counter_s < last and self._last_time is not None:
                self._boot_s = self._last_time
                note = (f"uptime reset: column {self.column!r} went from {last:g} s back to "
                        f"{counter_s:g} s "
                        f"(a reboot); mission time continues from the last good time "
                        f"{self._last_time:g} s plus {counter_s:g} s")
            time_s = self._boot_s + counter_s
        else:
            time_s = counter_s + self.config.offset_s
        self._last_counter, self._last_time = counter_s, time_s
        return time_s, note


def mrp_from_quaternion_columns(q: np.ndarray, matrix: np.ndarray, vector_only: bool) -> np.ndarray:
    """``3 x rows`` MRPs (``|sigma| <= 1``) of [BN] from reported quaternions (``4 x rows``).

    ``vector_only``: components 0..2 are the vector part and the scalar is rebuilt, non-negative.
    The quaternion is normalised, mapped by ``matrix`` (the convention resolved on the ground)
    to the Euler parameters of [BN], and switched to the set with ``b0 >= 0`` (the shadow set of
    the MRPs); a zero quaternion gives NaN.
    """
    q = np.array(q, dtype=np.float64)
    if vector_only:
        v2 = q[0] * q[0] + q[1] * q[1] + q[2] * q[2]
        q = np.stack([q[0], q[1], q[2], np.sqrt(np.maximum(0.0, 1.0 - v2))])
    norm = np.sqrt((q * q).sum(axis=0))
    with np.errstate(invalid="ignore", divide="ignore"):
        b = matrix @ (q / norm)
        sign = np.where(b[0] < 0, -1.0, 1.0)
        return b[1:] * (sign / (1.0 + np.abs(b[0])))


def mrp_from_quaternion(q: list[float], rows: list[list[float]], vector_only: bool) -> list[float]:
    """One record's :func:`mrp_from_quaternion_columns` in scalar arithmetic (``rows``: the
    map's rows); a zero quaternion gives NaN."""
    q0, q1, q2, q3 = q
    if vector_only:
        q3 = max(0.0, 1.0 - q0 * q0 - q1 * q1 - q2 * q2) ** 0.5
    norm = (q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3) ** 0.5
    if norm == 0.0:
        return [math.nan] * 3
    q0, q1, q2, q3 = q0 / norm, q1 / norm, q2 / norm, q3 / norm
    b = [r[0] * q0 + r[1] * q1 + r[2] * q2 + r[3] * q3 for r in rows]
    d = (1.0 if b[0] >= 0 else -1.0) / (1.0 + abs(b[0]))
    return [b[1] * d, b[2] * d, b[3] * d]


def quaternion_problem(q: np.ndarray, vector_only: bool, tolerance: float) -> str | None:
    """Why a reported quaternion is refused, or None (a zero one: the estimator is off)."""
    q0, q1, q2, q3 = q.tolist() if isinstance(q, np.ndarray) else q  # floats: the same bits
    v2 = float(q0 * q0 + q1 * q1 + q2 * q2)
    if vector_only:
        if v2 > (1.0 + tolerance) ** 2:
            return f"its vector part has norm {v2 ** 0.5:.4g} > 1 (beyond the tolerance {tolerance:g})"
        return None
    norm = (v2 + float(q3 * q3)) ** 0.5
    if norm == 0.0:
        return "it is all zero (the attitude estimator is off?)"
    if abs(norm - 1.0) > tolerance:
        return f"its norm is {norm:.4g}, beyond 1 +- {tolerance:g}"
    return None
