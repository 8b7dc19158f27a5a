"""A TLE's state: SGP4 (the ``sgp4`` package) at the TLE's epoch, rotated from TEME to J2000.

Every engine's inertial axes are the Earth's mean equator and equinox of J2000 (EME2000).
:func:`schemas.frames.teme_to_j2000`, the rotation the translator uses for a TEME attitude
frame too, takes SGP4's TEME by the equation of the equinoxes, the IAU 1980 nutation's largest
terms and the IAU 1976 precession to J2000 (Vallado, *Fundamentals of Astrodynamics*, sec. 3.7);
the frame bias J2000 -> GCRF (about 20 mas) is left out.
"""

from __future__ import annotations

from datetime import datetime, timedelta

import numpy as np

from schemas.frames import teme_to_j2000
from schemas.orbit import tle_epoch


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
