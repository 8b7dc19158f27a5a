"""The space environment, batched over time: Sun direction, shadow, Earth's magnetic field.

- Sun: the Astronomical Almanac's low-precision solar coordinates (accurate to about 0.01 deg
  from 1950 to 2050), in the mean equator and equinox of date, treated as inertial.
- Shadow: a cylindrical Earth shadow (no penumbra). For a 500 km orbit this shifts entry and
  exit by a few seconds from the conical model's half-shadow point.
- Magnetic field: the tilted (centred) dipole of IGRF-13's degree-1 coefficients at 2020.0,
  ``B = (R_E / r)^3 [3 (m . r_hat) r_hat - m]`` with ``m = (g11, h11, g10)`` in Earth-fixed axes,
  rotated to inertial with the Greenwich mean sidereal angle.

Times are seconds since J2000.0 (2000-01-01 12:00 UTC; UTC is used for UT1 and TT, which is
within a minute and far inside the low-precision models' error).
"""

from __future__ import annotations

from datetime import UTC, datetime

import numpy as np

from schemas.orbit import R_EARTH

J2000 = datetime(2000, 1, 1, 12, 0, 0, tzinfo=UTC)
#: [m] One astronomical unit.
AU_M = 149_597_870_700.0
#: [W/m**2] Solar irradiance at 1 AU (the value Basilisk uses).
SOLAR_FLUX_1AU = 1361.0
#: [T] IGRF-13 (2020.0) degree-1 Gauss coefficients g10, g11, h11.
IGRF_G10_T, IGRF_G11_T, IGRF_H11_T = -29404.8e-9, -1450.9e-9, 4652.5e-9
#: [rad/s] Earth's sidereal rotation rate.
OMEGA_EARTH = 7.2921158553e-5
_DEG = np.pi / 180.0


def seconds_since_j2000(when: datetime) -> float:
    """[s] Seconds from J2000.0 to ``when`` (UTC)."""
    return (when - J2000).total_seconds()


def sun_direction_N(t_j2000_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit Sun direction in inertial axes and the Sun distance [m], at each time.

    Astronomical Almanac low-precision formulas (also Vallado, *Fundamentals of Astrodynamics*,
    algorithm 29), the ecliptic longitude moved from the equinox of date back to J2000's by the
    general precession (1.397 deg per century): the orbit's axes (``twin.physics.orbit``).
    """
    n = np.asarray(t_j2000_s) / 86400.0
    L = (280.460 + 0.9856474 * n) * _DEG
    g = (357.528 + 0.9856003 * n) * _DEG
    lam = (L + (1.915 * np.sin(g) + 0.020 * np.sin(2.0 * g)) * _DEG
           - 1.396971 * n / 36525.0 * _DEG)
    eps = (23.439 - 4.0e-7 * n) * _DEG
    dist_au = 1.00014 - 0.01671 * np.cos(g) - 0.00014 * np.cos(2.0 * g)
    s = np.sin(lam)
    return np.stack((np.cos(lam), np.cos(eps) * s, np.sin(eps) * s), axis=-1), dist_au * AU_M


def solar_flux(sun_distance_m: np.ndarray) -> np.ndarray:
    """[W/m**2] Solar irradiance at the given Sun distance."""
    return SOLAR_FLUX_1AU * (AU_M / sun_distance_m) ** 2


def sunlit_cylindrical(r_N: np.ndarray, sun_N: np.ndarray) -> np.ndarray:
    """1.0 where the spacecraft is sunlit, 0.0 in the cylindrical Earth shadow."""
    along = np.sum(r_N * sun_N, axis=-1)
    perp2 = np.sum(r_N * r_N, axis=-1) - along * along
    return np.where((along > 0.0) | (perp2 > R_EARTH * R_EARTH), 1.0, 0.0)


def gmst_rad(t_j2000_s: np.ndarray) -> np.ndarray:
    """[rad] Greenwich mean sidereal angle (IAU 1982, linear term; Vallado eq. 3-45)."""
    d = np.asarray(t_j2000_s) / 86400.0
    return np.mod((280.46061837 + 360.98564736629 * d) * _DEG, 2.0 * np.pi)


def dipole_N(t_j2000_s: np.ndarray) -> np.ndarray:
    """[T] The tilted dipole vector ``(g11, h11, g10)`` rotated to inertial axes."""
    th = gmst_rad(t_j2000_s)
    c, s = np.cos(th), np.sin(th)
    return np.stack(
        (c * IGRF_G11_T - s * IGRF_H11_T, s * IGRF_G11_T + c * IGRF_H11_T, np.full_like(c, IGRF_G10_T)),
        axis=-1,
    )


def magnetic_field_N(r_N: np.ndarray, t_j2000_s: np.ndarray) -> np.ndarray:
    """[T] Earth's field at ``r_N`` [m] (tilted dipole), inertial axes."""
    m = dipole_N(t_j2000_s)
    r2 = np.sum(r_N * r_N, axis=-1, keepdims=True)
    r = np.sqrt(r2)
    r_hat = r_N / r
    k = (R_EARTH / r) ** 3
    return k * (3.0 * np.sum(m * r_hat, axis=-1, keepdims=True) * r_hat - m)
