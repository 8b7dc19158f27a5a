"""The orbit model against textbook values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from schemas.orbit import MU_EARTH, R_EARTH, Orbit
from twin.physics.orbit import OrbitModel


def _orbit(**fields) -> Orbit:
    return Orbit(epoch="2021-03-20T12:00:00Z", **fields)


def test_orbital_period_500km_matches_textbook():
    # Vallado, Fundamentals of Astrodynamics, eq. 2-52: T = 2 pi sqrt(a^3 / mu).
    # At 500 km: a = 6878.14 km -> T = 5676.98 s (94.6 min).
    model = OrbitModel.from_orbit(_orbit(altitude="500 km", inclination="51.6 deg", j2=False))
    assert model.period_s == pytest.approx(5676.98, abs=0.05)
    r0, v0 = model.state(np.array(0.3), np.array(0.0))
    r1, v1 = model.state(np.array(0.3), np.array(model.period_s))
    np.testing.assert_allclose(r1, r0, atol=1e-3)
    assert np.linalg.norm(v0) == pytest.approx(math.sqrt(MU_EARTH / (R_EARTH + 500e3)), rel=1e-12)


def test_j2_nodal_regression_of_a_sun_synchronous_orbit():
    # A 700 km orbit at 98.19 deg is Sun-synchronous: the node advances 360 deg per tropical
    # year, 1.991e-7 rad/s (Vallado, example 9-4; Wertz, SMAD table 6-3).
    model = OrbitModel.from_orbit(_orbit(altitude="700 km", inclination="98.19 deg"))
    assert model.raan_rate == pytest.approx(2 * math.pi / (365.2422 * 86400), rel=0.01)
