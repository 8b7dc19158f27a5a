"""Attitude kinematics and torques against textbook values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from schemas.orbit import MU_EARTH, R_EARTH
from twin.physics.attitude import (
    dcm_to_mrp,
    dcm_to_rpy,
    frame_rotation,
    gravity_gradient_torque,
    mrp_rate,
    mrp_to_dcm,
)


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
