"""Sun, shadow and magnetic field against textbook values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from schemas.orbit import R_EARTH, Orbit
from twin.physics.environment import magnetic_field_N, sun_direction_N, sunlit_cylindrical
from twin.physics.orbit import OrbitModel


def _orbit(**fields) -> Orbit:
    return Orbit(epoch="2021-03-20T12:00:00Z", **fields)


def test_eclipse_fraction_cylindrical_beta_zero():
    # Cylindrical shadow, beta = 0: fraction = asin(R_E / r) / pi (Wertz, SMAD eq. 5-3);
    # 500 km -> 0.3779, i.e. 35.8 min of a 94.6 min orbit.
    from datetime import UTC, datetime

    from twin.physics.environment import seconds_since_j2000

    model = OrbitModel.from_orbit(_orbit(altitude="500 km", inclination="0 deg", j2=False))
    t = np.linspace(0.0, model.period_s, 20001)[:-1]
    r, _ = model.state(np.zeros_like(t), t)
    t0 = seconds_since_j2000(datetime(2021, 3, 20, 9, 37, tzinfo=UTC))  # March equinox
    sun, _ = sun_direction_N(np.full_like(t, t0))
    # The Sun is in the equatorial plane of date: beta ~ 0 (0.1 deg off J2000's equator).
    assert abs(sun[0, 2]) < 3e-3
    fraction = 1.0 - sunlit_cylindrical(r, sun).mean()
    expected = math.asin(R_EARTH / (R_EARTH + 500e3)) / math.pi
    assert expected == pytest.approx(0.3779, abs=5e-4)
    assert fraction == pytest.approx(expected, abs=1e-3)


def test_sun_direction_at_the_solstice():
    # June solstice 2021-06-21 03:32 UTC: ecliptic longitude 90 deg, declination +23.44 deg.
    from datetime import UTC, datetime

    from twin.physics.environment import seconds_since_j2000

    s, d = sun_direction_N(np.array(seconds_since_j2000(datetime(2021, 6, 21, 3, 32, tzinfo=UTC))))
    assert math.degrees(math.asin(s[2])) == pytest.approx(23.44, abs=0.02)
    assert d == pytest.approx(1.0163 * 1.495978707e11, rel=1e-3)


def test_dipole_field_magnitude_at_the_equator():
    # Centred dipole: |B| = B0 (R/r)^3 at the magnetic equator, B0 = 29.8 uT (IGRF-13 2020).
    r = np.array([R_EARTH, 0.0, 0.0])
    b0 = np.linalg.norm(magnetic_field_N(r, np.array(0.0)))
    assert 29.8e-6 <= b0 <= 2 * 29.8e-6  # between equator and pole
    pole = magnetic_field_N(np.array([0.0, 0.0, R_EARTH]), np.array(0.0))
    assert pole[2] < 0  # the field points down (into the Earth) at the north pole
