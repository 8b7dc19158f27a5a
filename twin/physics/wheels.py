"""A wheel set's null space: wheel speeds that hold no momentum.

With more wheels than axes (sixu's four-wheel pyramid) a set of speeds ``Omega`` holds the body
momentum ``G Omega`` (``G``: each wheel's axis times its spin inertia, body axes), and any
component of ``Omega`` in the null space of ``G`` holds none: wheels spinning against each other
at high speed, costing power and headroom. A pyramid's ADCS runs null-motion control for this:
wheel torques in the null space exert no body torque, so it steers the speeds to the
minimum-norm split of the momentum they must hold, ``G^+ G Omega``. The twin distributes every
wheel torque minimum-norm (``G^+``, as Basilisk's ``rwMotorTorque`` does), which adds no null
component, so a start at the minimum-norm split stays there: :func:`minimum_norm_speeds` is
applied where the engines draw their initial wheel speeds.
"""

from __future__ import annotations

import numpy as np


def has_null_space(wheel_matrix: np.ndarray) -> bool:
    """True when the wheels ``(3, W)`` can spin without holding momentum (rank below ``W``)."""
    return int(np.linalg.matrix_rank(wheel_matrix)) < wheel_matrix.shape[1]


def minimum_norm_speeds(wheel_speeds: np.ndarray, wheel_matrix: np.ndarray,
                        wheel_pinv: np.ndarray) -> np.ndarray:
    """[rad/s] The smallest speeds (2-norm) that hold the same momentum as ``wheel_speeds``.

    Args:
        wheel_speeds: [rad/s] Speeds, shape (..., W).
        wheel_matrix: [kg*m**2] ``G``, each wheel's axis times its spin inertia, shape (3, W).
        wheel_pinv: ``G^+``, shape (W, 3).
    """
    return (wheel_speeds @ wheel_matrix.T) @ wheel_pinv.T


__all__ = ["has_null_space", "minimum_norm_speeds"]
