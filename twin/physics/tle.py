"""A TLE's state: SGP4 (the ``sgp4`` package) at the TLE's epoch, rotated from TEME to J2000.

Every engine's inertial axes are the Earth's mean equator and equinox of J2000 (EME2000).
:func:`teme_to_j2000` rotates SGP4's TEME by the equation of the equinoxes (TEME -> true of date),
the IAU 1980 nutation's largest terms (-> mean of date) and the IAU 1976 precession (-> J2000),
Vallado's TEME -> J2000 route (*Fundamentals of Astrodynamics*, sec. 3.7); the frame bias
J2000 -> GCRF (about 20 mas) and the nutation terms below 0.05 arcsec are left out.
"""

from __future__ import annotations

import math
from datetime import datetime, timedelta

import numpy as np

from schemas.orbit import tle_epoch
from twin.physics.environment import seconds_since_j2000

_ARCSEC = math.pi / (180.0 * 3600.0)
#: IAU 1980 nutation, the terms above 0.05 arcsec: multipliers of (l, l', F, D, Omega) and
#: the coefficients of sin (dpsi) and cos (deps) in arcsec (Seidelmann 1982, table 1).
_NUTATION = (
    ((0, 0, 0, 0, 1), -17.1996, -0.01742, 9.2025, 0.00089),
    ((0, 0, 2, -2, 2), -1.3187, -0.00016, 0.5736, -0.00031),
    ((0, 0, 2, 0, 2), -0.2274, -0.00002, 0.0977, -0.00005),
    ((0, 0, 0, 0, 2), 0.2062, 0.00002, -0.0895, 0.00005),
    ((0, 1, 0, 0, 0), 0.1426, -0.00034, 0.0054, -0.00001),
    ((1, 0, 0, 0, 0), 0.0712, 0.00001, -0.0007, 0.0),
    ((0, 1, 2, -2, 2), -0.0517, 0.00012, 0.0224, -0.00006),
    ((0, 0, 2, 0, 1), -0.0386, -0.00004, 0.0200, 0.0),
    ((1, 0, 2, 0, 2), -0.0301, 0.0, 0.0129, -0.00001),
    ((0, -1, 2, -2, 2), 0.0217, -0.00005, -0.0095, 0.00003),
)


def _rot(axis: int, angle: float) -> np.ndarray:
    """Frame (passive) rotation by ``angle`` about coordinate ``axis`` (0, 1, 2)."""
    c, s = math.cos(angle), math.sin(angle)
    j, k = (axis + 1) % 3, (axis + 2) % 3
    R = np.eye(3)
    R[j, j], R[j, k], R[k, j], R[k, k] = c, s, -s, c
    return R


def teme_to_j2000(when: datetime) -> np.ndarray:
    """The rotation ``r_J2000 = R r_TEME`` at UTC ``when`` (see the module docstring).

    UTC stands in for TT and UT1 (a minute in the precession angles: micro-arcseconds).
    """
    T = float(seconds_since_j2000(when)) / (86400.0 * 36525.0)
    zeta = (2306.2181 * T + 0.30188 * T**2 + 0.017998 * T**3) * _ARCSEC
    theta = (2004.3109 * T - 0.42665 * T**2 - 0.041833 * T**3) * _ARCSEC
    z = (2306.2181 * T + 1.09468 * T**2 + 0.018203 * T**3) * _ARCSEC
    precession = _rot(2, -z) @ _rot(1, theta) @ _rot(2, -zeta)  # J2000 -> mean of date
    deg = math.pi / 180.0
    args = np.array([
        134.96340251 + 477198.8675605 * T,  # l, the Moon's mean anomaly
        357.52910918 + 35999.0502911 * T,  # l', the Sun's
        93.27209062 + 483202.0174577 * T,  # F
        297.85019547 + 445267.1114469 * T,  # D
        125.04455501 - 1934.1362619 * T,  # Omega, the Moon's node
    ]) * deg
    dpsi = deps = 0.0
    for mult, s0, s1, c0, c1 in _NUTATION:
        x = float(np.dot(mult, args))
        dpsi += (s0 + s1 * T) * math.sin(x)
        deps += (c0 + c1 * T) * math.cos(x)
    dpsi, deps = dpsi * _ARCSEC, deps * _ARCSEC
    eps = (84381.448 - 46.8150 * T - 0.00059 * T**2 + 0.001813 * T**3) * _ARCSEC
    nutation = _rot(0, -(eps + deps)) @ _rot(2, -dpsi) @ _rot(0, eps)  # mean -> true of date
    equinoxes = _rot(2, -dpsi * math.cos(eps))  # TEME -> true of date
    return precession.T @ nutation.T @ equinoxes


def tle_state(tle: tuple[str, str]) -> tuple[datetime, np.ndarray, np.ndarray]:
    """SGP4's state at a TLE's epoch in J2000 axes: (epoch UTC, r [m], v [m/s])."""
    from sgp4.api import Satrec

    sat = Satrec.twoline2rv(*tle)
    err, r_km, v_km_s = sat.sgp4(sat.jdsatepoch, sat.jdsatepochF)
    if err:
        raise ValueError(f"orbit.tle: SGP4 cannot propagate this TLE (sgp4 error code {err})")
    epoch = tle_epoch(tle)
    R = teme_to_j2000(epoch)
    return epoch, R @ (np.array(r_km) * 1e3), R @ (np.array(v_km_s) * 1e3)


def sgp4_positions(tle: tuple[str, str], t_s: np.ndarray) -> np.ndarray:
    """[m] SGP4's positions ``t_s`` seconds after the TLE's epoch, J2000 axes, shape (k, 3)."""
    from sgp4.api import Satrec

    sat = Satrec.twoline2rv(*tle)
    epoch = tle_epoch(tle)
    out = np.empty((len(t_s), 3))
    for k, t in enumerate(np.asarray(t_s, dtype=float)):
        err, r_km, _ = sat.sgp4(sat.jdsatepoch, sat.jdsatepochF + t / 86400.0)
        if err:
            raise ValueError(f"orbit.tle: SGP4 fails {t:.0f} s after the epoch (code {err})")
        out[k] = teme_to_j2000(epoch + timedelta(seconds=float(t))) @ (np.array(r_km) * 1e3)
    return out
