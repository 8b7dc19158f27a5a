"""Momentum dumping against the textbook law."""

from __future__ import annotations

import numpy as np

from twin.physics.momentum import magnetorquer_dipoles, magnetorquer_torque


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
