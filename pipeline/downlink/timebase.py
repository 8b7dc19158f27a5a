"""One time base in every ground table: mission time, with UTC alongside when the epoch is known.

Every time the downlink carries is mission time (``time_s``: SI seconds since the mission's
epoch, the orbit epoch). The layout carries that epoch (``PacketLayout.epoch_utc``, from the
bundle), so the ground adds ``time [UTC]`` next to ``time [s]``: the epoch plus the elapsed
seconds, less the leap seconds inserted in between (``schemas.leap_seconds``), since mission
time is a uniform count and UTC is not. A time inside an inserted leap second shows as the
second after it (a ``datetime`` has no 23:59:60).
"""

from __future__ import annotations

from datetime import UTC, datetime

import polars as pl

from schemas.leap_seconds import TAI_MINUS_UTC

#: Name and type of the UTC column beside ``time [s]``.
UTC_COLUMN = "time [UTC]"
UTC_DTYPE = pl.Datetime("us", "UTC")


def epoch_of(text: str | None) -> datetime | None:
    """The layout's epoch as an aware UTC datetime (None when it has none)."""
    if not text:
        return None
    when = datetime.fromisoformat(text)
    return when.astimezone(UTC) if when.tzinfo is not None else when.replace(tzinfo=UTC)


def utc_expr(seconds: pl.Expr, epoch: datetime) -> pl.Expr:
    """UTC of mission time ``seconds`` (a float column) counted from ``epoch``."""
    micros = (seconds * 1e6).round().cast(pl.Int64, strict=False)
    naive = pl.lit(epoch, dtype=UTC_DTYPE) + pl.duration(microseconds=micros)
    before = [s for start, s in TAI_MINUS_UTC if start <= epoch]
    level = before[-1] if before else TAI_MINUS_UTC[0][1]
    leaps = pl.lit(0, dtype=pl.Int64)
    for start, s in TAI_MINUS_UTC:  # the leap seconds after the epoch, each where it applies
        if start > epoch:
            leaps = leaps + pl.when(naive >= pl.lit(start, dtype=UTC_DTYPE)).then(s - level).otherwise(0)
            level = s
    return (naive - pl.duration(seconds=leaps)).cast(UTC_DTYPE)


def with_utc(df: pl.DataFrame, epoch_utc: str | None, column: str = "time [s]") -> pl.DataFrame:
    """``df`` with :data:`UTC_COLUMN` right after ``column`` (null where the epoch is unknown
    or the time is null or not finite)."""
    if column not in df.columns:
        return df
    epoch = epoch_of(epoch_utc)
    t = pl.col(column)
    utc = (pl.lit(None, dtype=UTC_DTYPE) if epoch is None else
           pl.when(t.is_finite() & (t.abs() < 1e11)).then(utc_expr(t, epoch)).otherwise(None))
    out = df.with_columns(utc.alias(UTC_COLUMN))
    names = [c for c in df.columns if c != UTC_COLUMN]
    at = names.index(column) + 1
    return out.select([*names[:at], UTC_COLUMN, *names[at:]])


def utc_text(seconds: float | None, epoch_utc: str | None) -> str:
    """One mission time as UTC text for a report (``-`` when unknown)."""
    epoch = epoch_of(epoch_utc)
    if epoch is None or seconds is None or not abs(seconds) < 1e11:
        return "-"
    df = pl.DataFrame({"t": [float(seconds)]}).select(utc_expr(pl.col("t"), epoch).alias("u"))
    return df["u"][0].strftime("%Y-%m-%dT%H:%M:%S.%fZ")
