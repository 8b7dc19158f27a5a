"""Inertial frames on the ground: the fixed rotation from TEME to J2000 at a mission epoch.

The twin's inertial frame ``N`` is treated as J2000 (GCRF differs from it by the frame bias,
under 0.03 arcsec). An ADCS that reports its attitude in TEME (the SGP4 frame) needs the
rotation [J2000 <- TEME] = P^T N^T R3(-Eq): the equation of the equinoxes (TEME -> true of
date), the IAU 1980 nutation (-> mean of date) and the IAU 1976 precession (-> J2000), after
Vallado, *Fundamentals of Astrodynamics and Applications*, 4th ed., sec. 3.7. It is resolved
once, at the mission epoch, into a fixed rotation: the precession of the equinox (50.3 arcsec
per year) is then the error a mission far from its epoch sees, and the nutation series below
keeps its ten largest terms (the rest sum to under 0.1 arcsec). UTC stands in for TT and UT1
(a minute of time moves these angles by under 0.001 arcsec).
"""

from __future__ import annotations

import math
from datetime import UTC, datetime

import numpy as np

_ARCSEC = math.pi / (180.0 * 3600.0)
_J2000 = datetime(2000, 1, 1, 12, 0, 0, tzinfo=UTC)
#: [arcsec/year] Drift of the fixed rotation away from its epoch (general precession).
PRECESSION_ARCSEC_PER_YEAR = 50.29
#: IAU 1980 nutation, ten largest terms: multipliers of (l, l', F, D, Omega), then
#: dpsi = (A + B T) sin(arg), deps = (C + D T) cos(arg), in 0.0001 arcsec.
_NUTATION = (
    ((0, 0, 0, 0, 1), -171996.0, -174.2, 92025.0, 8.9),
    ((0, 0, 2, -2, 2), -13187.0, -1.6, 5736.0, -3.1),
    ((0, 0, 2, 0, 2), -2274.0, -0.2, 977.0, -0.5),
    ((0, 0, 0, 0, 2), 2062.0, 0.2, -895.0, 0.5),
    ((0, 1, 0, 0, 0), 1426.0, -3.4, 54.0, -0.1),
    ((1, 0, 0, 0, 0), 712.0, 0.1, -7.0, 0.0),
    ((0, 1, 2, -2, 2), -517.0, 1.2, 224.0, -0.6),
    ((0, 0, 2, 0, 1), -386.0, -0.4, 200.0, 0.0),
    ((1, 0, 2, 0, 2), -301.0, 0.0, 129.0, -0.1),
    ((0, -1, 2, -2, 2), 217.0, -0.5, -95.0, 0.3),
)


def _rot1(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]])


def _rot2(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])


def _rot3(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


def _centuries(when: datetime) -> float:
    if when.tzinfo is None:
        when = when.replace(tzinfo=UTC)
    return (when - _J2000).total_seconds() / (86400.0 * 36525.0)


def nutation(when: datetime) -> tuple[float, float, float]:
    """(dpsi, deps, mean obliquity) [rad] at ``when`` (IAU 1980, ten terms; IAU 1976 obliquity)."""
    T = _centuries(when)
    deg = math.pi / 180.0
    args = (
        (134.96340251 + 477198.8675605 * T) * deg,  # l, the Moon's mean anomaly
        (357.52910918 + 35999.0502911 * T) * deg,  # l', the Sun's mean anomaly
        (93.27209062 + 483202.0174577 * T) * deg,  # F
        (297.85019547 + 445267.1114469 * T) * deg,  # D
        (125.04455501 - 1934.1362619 * T) * deg,  # Omega
    )
    dpsi = deps = 0.0
    for mult, a, b, c, d in _NUTATION:
        arg = sum(m * x for m, x in zip(mult, args, strict=True))
        dpsi += (a + b * T) * math.sin(arg)
        deps += (c + d * T) * math.cos(arg)
    eps = (84381.448 - 46.8150 * T - 0.00059 * T**2 + 0.001813 * T**3) * _ARCSEC
    return dpsi * 1e-4 * _ARCSEC, deps * 1e-4 * _ARCSEC, eps


def teme_to_j2000(when: datetime) -> np.ndarray:
    """[J2000 <- TEME] at ``when``: ``r_J2000 = M @ r_TEME``."""
    T = _centuries(when)
    zeta = (2306.2181 * T + 0.30188 * T**2 + 0.017998 * T**3) * _ARCSEC
    theta = (2004.3109 * T - 0.42665 * T**2 - 0.041833 * T**3) * _ARCSEC
    z = (2306.2181 * T + 1.09468 * T**2 + 0.018203 * T**3) * _ARCSEC
    precession = _rot3(-z) @ _rot2(theta) @ _rot3(-zeta)  # r_MOD = P r_J2000
    dpsi, deps, eps = nutation(when)
    nut = _rot1(-(eps + deps)) @ _rot3(-dpsi) @ _rot1(eps)  # r_TOD = N r_MOD
    eq_equinox = dpsi * math.cos(eps)
    teme_to_tod = _rot3(-eq_equinox)  # r_TOD = R3(-Eq) r_TEME
    return precession.T @ nut.T @ teme_to_tod


#: Frames an ADCS may report in -> [J2000 <- frame] at the mission epoch.
def frame_to_j2000(frame: str, when: datetime) -> np.ndarray:
    """[J2000 <- ``frame``] for ``J2000``, ``GCRF`` (identity to the frame bias) or ``TEME``.

    Raises:
        ValueError: an unknown frame.
    """
    if frame in ("J2000", "GCRF"):
        return np.eye(3)
    if frame == "TEME":
        return teme_to_j2000(when)
    raise ValueError(f"unknown reference frame {frame!r}; known: J2000, GCRF, TEME")
