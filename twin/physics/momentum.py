"""Momentum management: magnetorquer dumping with the cross-product law, and thrusters.

The cross-product law (Camillo & Markley 1980; Markley & Crassidis, *Fundamentals of Spacecraft
Attitude Determination and Control*, sec. 7.5) commands ``m = k (h x B) / |B|^2``; the torque
``m x B = -k h_perp`` removes only the part of the wheel momentum ``h`` perpendicular to ``B``.
The commanded dipole is mapped to the rods (minimum norm) and each rod is clipped to its limit.
"""

from __future__ import annotations

import numpy as np

from twin.physics.attitude import cross


def magnetorquer_dipoles(
    h_B: np.ndarray, B_B: np.ndarray, gain: float, rod_pinv: np.ndarray, rod_max: np.ndarray
) -> np.ndarray:
    """[A*m**2] Rod dipoles of the cross-product law, clipped per rod, shape (..., M).

    Args:
        h_B: [N*m*s] Wheel momentum to dump, body axes.
        B_B: [T] Magnetic field, body axes.
        gain: [1/s] Dumping gain k.
        rod_pinv: Minimum-norm map from a body dipole to rod dipoles, shape (M, 3).
        rod_max: [A*m**2] Each rod's limit, shape (M,).
    """
    b2 = np.sum(B_B * B_B, axis=-1, keepdims=True)
    m_B = gain * cross(h_B, B_B) / np.maximum(b2, 1e-30)
    rods = m_B @ rod_pinv.T
    return np.clip(rods, -rod_max, rod_max)


def magnetorquer_torque(rod_dipoles: np.ndarray, rod_axes: np.ndarray, B_B: np.ndarray) -> np.ndarray:
    """[N*m] Torque ``m x B`` of the rods' total dipole."""
    return cross(rod_dipoles @ rod_axes, B_B)


def magnetorquer_power(rod_dipoles: np.ndarray, rod_max: np.ndarray, rod_power: np.ndarray):
    """[W] Rod power, linear in each rod's |dipole|."""
    return np.sum(np.abs(rod_dipoles) / rod_max * rod_power, axis=-1)


def thruster_torque(h_B: np.ndarray, gain: float, torque_max: np.ndarray) -> np.ndarray:
    """[N*m] Thruster dumping torque ``-k h``, clipped per axis to what the thrusters give."""
    return np.clip(-gain * h_B, -torque_max, torque_max)
