"""TAI - UTC over time: the leap-second table, resolved on the ground when a bundle is built.

Source: IERS Bulletin C (``Leap_Second.dat``, IERS Earth Orientation Centre, Paris
Observatory), every leap second from 1972 to the last one, at the end of 2016. Checked against
the IERS ``leap-seconds.list`` in Debian's tzdata 2026f ("File expires on 28 June 2027": no leap
second announced before then); :data:`VALID_UNTIL` says how far this copy is known to hold.
Onboard nothing reads it: a clock's offset is a plain number in the bundle
(:class:`schemas.telemetry.ClockConfig`).
"""

from __future__ import annotations

from datetime import UTC, datetime

#: (UTC date from which it holds, TAI - UTC [s]).
TAI_MINUS_UTC: tuple[tuple[datetime, int], ...] = tuple(
    (datetime(y, m, 1, tzinfo=UTC), s)
    for y, m, s in (
        (1972, 1, 10), (1972, 7, 11), (1973, 1, 12), (1974, 1, 13), (1975, 1, 14),
        (1976, 1, 15), (1977, 1, 16), (1978, 1, 17), (1979, 1, 18), (1980, 1, 19),
        (1981, 7, 20), (1982, 7, 21), (1983, 7, 22), (1985, 7, 23), (1988, 1, 24),
        (1990, 1, 25), (1991, 1, 26), (1992, 7, 27), (1993, 7, 28), (1994, 7, 29),
        (1996, 1, 30), (1997, 7, 31), (1999, 1, 32), (2006, 1, 33), (2009, 1, 34),
        (2012, 7, 35), (2015, 7, 36), (2017, 1, 37),
    )
)
#: The table is known to hold until this date (the latest Bulletin C it follows).
VALID_UNTIL = datetime(2027, 6, 28, tzinfo=UTC)
#: [s] TAI - GPS time (GPS time was UTC at its epoch, 1980-01-06, when TAI - UTC was 19 s).
TAI_MINUS_GPS = 19


def tai_minus_utc(when: datetime) -> int:
    """[s] TAI - UTC at ``when`` (UTC).

    Raises:
        ValueError: ``when`` is before 1972 (no integral leap seconds then).
    """
    if when.tzinfo is None:
        when = when.replace(tzinfo=UTC)
    if when < TAI_MINUS_UTC[0][0]:
        raise ValueError(f"no leap-second offset before 1972-01-01, got {when.isoformat()}")
    offset = TAI_MINUS_UTC[0][1]
    for start, seconds in TAI_MINUS_UTC:
        if when >= start:
            offset = seconds
    return offset
