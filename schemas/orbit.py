"""The orbit: Keplerian elements with an epoch, or a two-line element set."""

from __future__ import annotations

import math
from datetime import UTC, datetime, timedelta
from typing import Literal

from pydantic import Field, field_validator, model_validator

from schemas.quantity import Q
from schemas.specs import Frozen

#: [m**3/s**2] Earth's gravitational parameter (EGM96/WGS-84 value used by Basilisk).
MU_EARTH = 398600.4418e9
#: [m] Earth's equatorial radius (WGS-84).
R_EARTH = 6378136.6
#: Earth's J2 zonal coefficient (EGM96).
J2_EARTH = 1.08262668e-3


class Orbit(Frozen):
    """Where the spacecraft flies.

    Give either ``altitude`` or ``semi_major_axis`` with the other elements, or a ``tle``.

    Attributes:
        epoch: UTC epoch of the elements (ISO 8601).
        semi_major_axis: [m] Semi-major axis.
        altitude: [m] Altitude of a circular orbit above the equatorial radius.
        eccentricity: Eccentricity, 0 <= e < 1.
        inclination: [rad] Inclination.
        raan: [rad] Right ascension of the ascending node.
        arg_perigee: [rad] Argument of perigee.
        true_anomaly: [rad] True anomaly at epoch.
        elements: What the elements above are: ``osculating`` (the default: the instantaneous
            orbit at the epoch, as a numerical propagator such as Basilisk reads them) or
            ``mean`` (Brouwer's mean elements, J2 short-period terms averaged out). Every engine
            starts from the same osculating state either way.
        tle: Two-line element set; replaces the elements above when given (its state is SGP4's
            at the TLE's epoch, so ``elements`` does not apply).
        min_altitude: [m] Below this altitude the episode fails.
        j2: Include the J2 perturbation.
    """

    epoch: datetime | None = None
    semi_major_axis: Q("length", positive=True) | None = None  # type: ignore[valid-type]
    altitude: Q("length", positive=True) | None = None  # type: ignore[valid-type]
    eccentricity: float = Field(default=0.0, ge=0, lt=1)
    inclination: Q("angle") = 0.0  # type: ignore[valid-type]
    raan: Q("angle") = 0.0  # type: ignore[valid-type]
    arg_perigee: Q("angle") = 0.0  # type: ignore[valid-type]
    true_anomaly: Q("angle") = 0.0  # type: ignore[valid-type]
    elements: Literal["osculating", "mean"] | None = None
    tle: tuple[str, str] | None = None
    min_altitude: Q("length", positive=True) = 200e3  # type: ignore[valid-type]
    j2: bool = True

    @field_validator("epoch")
    @classmethod
    def _utc(cls, v: datetime | None) -> datetime | None:
        return v if v is None or v.tzinfo else v.replace(tzinfo=UTC)

    @field_validator("tle")
    @classmethod
    def _tle(cls, v: tuple[str, str] | None) -> tuple[str, str] | None:
        if v is not None:
            parse_tle(v)
        return v

    @model_validator(mode="after")
    def _one_size(self) -> Orbit:
        given = [self.semi_major_axis is not None, self.altitude is not None, self.tle is not None]
        if sum(given) != 1:
            raise ValueError(
                "give exactly one of altitude (circular, e.g. \"500 km\"), semi_major_axis, or tle"
            )
        if self.tle is None and self.epoch is None:
            raise ValueError("Keplerian elements need an epoch, e.g. epoch: \"2021-03-20T12:00:00Z\"")
        if self.tle is not None and self.epoch is not None:
            raise ValueError("a TLE carries its own epoch; remove orbit.epoch")
        if self.tle is not None and self.elements is not None:
            raise ValueError(
                "a TLE's elements are SGP4's own (its state comes from SGP4 at the TLE's epoch); "
                "remove orbit.elements"
            )
        if self.tle is None and self.perigee_altitude_m <= self.min_altitude:
            raise ValueError(
                f"perigee altitude {self.perigee_altitude_m / 1e3:.1f} km is below min_altitude "
                f"{self.min_altitude / 1e3:.1f} km"
            )
        return self

    @property
    def keplerian(self) -> dict[str, float]:
        """Keplerian elements as the file gives them, in SI: a [m], e, i, raan, argp, nu [rad]
        (a TLE's are its mean elements; the twin's start state is ``twin.physics.orbit``'s)."""
        if self.tle is not None:
            return parse_tle(self.tle)
        a = self.semi_major_axis if self.semi_major_axis is not None else R_EARTH + self.altitude
        return {
            "a": a,
            "e": self.eccentricity,
            "i": self.inclination,
            "raan": self.raan,
            "argp": self.arg_perigee,
            "nu": self.true_anomaly,
        }

    @property
    def element_kind(self) -> Literal["osculating", "mean", "tle"]:
        """How the twin reads the elements: ``tle`` (SGP4), else ``elements`` (default
        ``osculating``)."""
        if self.tle is not None:
            return "tle"
        return self.elements or "osculating"

    @property
    def epoch_utc(self) -> datetime:
        """Epoch of the elements (the TLE's own epoch when a TLE is given)."""
        if self.tle is not None:
            return tle_epoch(self.tle)
        if self.epoch is None:  # unreachable after validation; kept for type checkers
            raise ValueError("orbit has neither an epoch nor a TLE")
        return self.epoch

    @property
    def perigee_altitude_m(self) -> float:
        """[m] Perigee altitude above the equatorial radius."""
        el = self.keplerian
        return el["a"] * (1 - el["e"]) - R_EARTH

    @property
    def period_s(self) -> float:
        """[s] Two-body orbital period."""
        return 2 * math.pi * math.sqrt(self.keplerian["a"] ** 3 / MU_EARTH)


def _tle_checksum(line: str) -> int:
    return sum(int(c) if c.isdigit() else (1 if c == "-" else 0) for c in line[:68]) % 10


def tle_epoch(tle: tuple[str, str]) -> datetime:
    """UTC epoch of a TLE (line 1, columns 19-32)."""
    field = tle[0][18:32]
    yy, day = int(field[:2]), float(field[2:])
    year = 2000 + yy if yy < 57 else 1900 + yy
    return datetime(year, 1, 1, tzinfo=UTC) + timedelta(days=day - 1)


def parse_tle(tle: tuple[str, str]) -> dict[str, float]:
    """Mean Keplerian elements from a TLE, in SI (true anomaly from the mean anomaly).

    Raises:
        ValueError: malformed lines or a bad checksum.
    """
    l1, l2 = (line.rstrip() for line in tle)
    for n, line in ((1, l1), (2, l2)):
        if len(line) < 69 or not line.startswith(f"{n} "):
            raise ValueError(f"TLE line {n}: expected 69 characters starting with '{n} '")
        if _tle_checksum(line) != int(line[68]):
            raise ValueError(f"TLE line {n}: checksum is {line[68]}, computed {_tle_checksum(line)}")
    try:
        i = math.radians(float(l2[8:16]))
        raan = math.radians(float(l2[17:25]))
        e = float("0." + l2[26:33].strip())
        argp = math.radians(float(l2[34:42]))
        mean_anomaly = math.radians(float(l2[43:51]))
        n_rev_day = float(l2[52:63])
    except ValueError as exc:
        raise ValueError(f"TLE line 2: cannot read the elements ({exc})") from exc
    n_rad_s = n_rev_day * 2 * math.pi / 86400.0
    a = (MU_EARTH / n_rad_s**2) ** (1 / 3)
    E = mean_anomaly
    for _ in range(30):
        E -= (E - e * math.sin(E) - mean_anomaly) / (1 - e * math.cos(E))
    nu = 2 * math.atan2(math.sqrt(1 + e) * math.sin(E / 2), math.sqrt(1 - e) * math.cos(E / 2))
    return {"a": a, "e": e, "i": i, "raan": raan, "argp": argp, "nu": nu % (2 * math.pi)}
