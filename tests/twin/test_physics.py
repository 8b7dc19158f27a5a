"""Physics of the twin against textbook values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from schemas.orbit import MU_EARTH, R_EARTH, Orbit
from twin.physics.attitude import (
    dcm_to_mrp,
    dcm_to_rpy,
    frame_rotation,
    gravity_gradient_torque,
    mrp_rate,
    mrp_to_dcm,
)
from twin.physics.environment import magnetic_field_N, sun_direction_N, sunlit_cylindrical
from twin.physics.momentum import magnetorquer_dipoles, magnetorquer_torque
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
    assert abs(sun[0, 2]) < 1e-3  # the Sun is in the equatorial plane: beta ~ 0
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


def test_gravity_gradient_torque_textbook():
    # Wertz SMAD eq. 11-9a: T = 3 mu / (2 R^3) |Iz - Iy| sin(2 theta) for a tilt theta about x.
    inertia = np.array([0.04187, 0.00667, 0.04187])  # a 3U CubeSat, long axis y
    theta = math.radians(30.0)
    R = R_EARTH + 500e3
    r_B = R * np.array([0.0, math.sin(theta), math.cos(theta)])
    tau = gravity_gradient_torque(r_B, inertia)
    expected = 3 * MU_EARTH / (2 * R**3) * (inertia[2] - inertia[1]) * math.sin(2 * theta)
    assert tau[0] == pytest.approx(expected, rel=1e-12)
    assert tau[1] == pytest.approx(0.0, abs=1e-20) and tau[2] == pytest.approx(0.0, abs=1e-20)
    # 3U CubeSat numbers: about 6e-8 N*m at 30 deg.
    assert abs(tau[0]) == pytest.approx(5.6e-8, rel=0.02)


def test_mrp_kinematics_integrate_to_the_principal_rotation():
    # Constant rate omega about e for time t: sigma = e tan(phi / 4), phi = |omega| t
    # (Schaub & Junkins eq. 3.149); integrated with RK4 from sigma = 0.
    e = np.array([1.0, 2.0, -2.0]) / 3.0
    omega = 0.02 * e
    sigma, dt = np.zeros(3), 0.5
    for _ in range(200):  # 100 s -> phi = 2 rad
        k1 = mrp_rate(sigma, omega)
        k2 = mrp_rate(sigma + 0.5 * dt * k1, omega)
        k3 = mrp_rate(sigma + 0.5 * dt * k2, omega)
        k4 = mrp_rate(sigma + dt * k3, omega)
        sigma = sigma + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    np.testing.assert_allclose(sigma, e * math.tan(2.0 / 4), atol=1e-10)
    np.testing.assert_allclose(mrp_to_dcm(sigma), frame_rotation(e, np.array(2.0)), atol=1e-10)


def test_mrp_dcm_round_trip_and_short_set():
    rng = np.random.default_rng(1)
    sig = rng.uniform(-1.5, 1.5, (50, 3))
    C = mrp_to_dcm(sig)
    back = dcm_to_mrp(C)
    assert np.all(np.linalg.norm(back, axis=-1) <= 1 + 1e-12)
    np.testing.assert_allclose(mrp_to_dcm(back), C, atol=1e-12)


def test_rpy_is_the_321_sequence():
    roll, pitch, yaw = 0.3, -0.4, 1.2

    def R1(a):
        return np.array([[1, 0, 0], [0, math.cos(a), math.sin(a)], [0, -math.sin(a), math.cos(a)]])

    def R2(a):
        return np.array([[math.cos(a), 0, -math.sin(a)], [0, 1, 0], [math.sin(a), 0, math.cos(a)]])

    def R3(a):
        return np.array([[math.cos(a), math.sin(a), 0], [-math.sin(a), math.cos(a), 0], [0, 0, 1]])

    np.testing.assert_allclose(dcm_to_rpy(R1(roll) @ R2(pitch) @ R3(yaw)), [roll, pitch, yaw])


def test_momentum_dumping_removes_only_the_part_perpendicular_to_B():
    # Cross-product law: m = k (h x B)/|B|^2 -> torque m x B = -k h_perp (Markley & Crassidis
    # sec. 7.5). Large rod limits, so no clipping.
    h = np.array([2e-3, -1e-3, 3e-3])
    B = np.array([1e-5, 2e-5, -3e-5])
    axes = np.eye(3)
    k = 0.003
    rods = magnetorquer_dipoles(h, B, k, np.linalg.pinv(axes.T), np.full(3, 100.0))
    tau = magnetorquer_torque(rods, axes, B)
    b = B / np.linalg.norm(B)
    h_perp = h - (h @ b) * b
    np.testing.assert_allclose(tau, -k * h_perp, rtol=1e-12, atol=1e-20)
    assert abs(tau @ b) < 1e-20  # nothing along B can be dumped
    # Clipped rods: each within its limit, torque still perpendicular to B.
    small = magnetorquer_dipoles(h, B, k, np.linalg.pinv(axes.T), np.full(3, 0.2))
    assert np.all(np.abs(small) <= 0.2)
    assert abs(magnetorquer_torque(small, axes, B) @ b) < 1e-20
