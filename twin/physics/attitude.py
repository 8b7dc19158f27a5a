"""Attitude kinematics and torques, batched over leading axes.

Conventions (Schaub & Junkins, *Analytical Mechanics of Space Systems*, 4th ed.):

- ``BN`` is the direction cosine matrix that maps inertial components to body components,
  ``v_B = BN @ v_N``.
- ``sigma_BN`` are modified Rodrigues parameters, kept in the short set ``|sigma| <= 1``.
- ``attitude_rpy`` is ``(roll, pitch, yaw)`` of the 3-2-1 Euler sequence,
  ``BN = R1(roll) R2(pitch) R3(yaw)``.
- Frame rotations are passive: ``frame_rotation(e, theta)`` maps components in the old frame to
  components in a frame turned by ``theta`` about ``e``.

Every function takes arrays with any number of leading (batch) axes.
"""

from __future__ import annotations

import numpy as np

from schemas.orbit import MU_EARTH


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product over the last axis (faster than ``np.cross`` on small batches)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out


def matvec(M: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``M @ v`` over the last two / last axis."""
    return np.einsum("...ij,...j->...i", M, v)


def matTvec(M: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``M.T @ v`` over the last two / last axis."""
    return np.einsum("...ji,...j->...i", M, v)


def skew(v: np.ndarray) -> np.ndarray:
    """The cross-product matrix ``[v x]``."""
    z = np.zeros_like(v[..., 0])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack(
        (np.stack((z, -w, y), -1), np.stack((w, z, -x), -1), np.stack((-y, x, z), -1)), -2
    )


def frame_rotation(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """DCM of a frame turned by ``angle`` [rad] about unit ``axis``: ``cos I + (1-cos) e e^T -
    sin [e x]`` (S&J eq. 3.61)."""
    c = np.cos(angle)[..., None, None]
    s = np.sin(angle)[..., None, None]
    eeT = axis[..., :, None] * axis[..., None, :]
    eye = np.eye(3)
    return c * eye + (1.0 - c) * eeT - s * skew(axis)


def mrp_to_dcm(sigma: np.ndarray) -> np.ndarray:
    """``[BN]`` from MRPs (S&J eq. 3.151)."""
    s2 = np.sum(sigma * sigma, axis=-1)[..., None, None]
    S = skew(sigma)
    return np.eye(3) + (8.0 * S @ S - 4.0 * (1.0 - s2) * S) / (1.0 + s2) ** 2


#: Where each quaternion component sits in (qk, d01, d02, d03, d12, d31, d23) for each k.
_QUAT_PERM = np.array([[0, 1, 2, 3], [1, 0, 4, 5], [2, 4, 0, 6], [3, 5, 6, 0]])


def dcm_to_quaternion(C: np.ndarray) -> np.ndarray:
    """Quaternion ``(q0, q1, q2, q3)`` (scalar first, ``q0 >= 0``) of a DCM (Sheppard's method)."""
    tr = np.trace(C, axis1=-2, axis2=-1)
    cand = np.stack(
        (
            0.25 * (1.0 + tr),
            0.25 * (1.0 + 2.0 * C[..., 0, 0] - tr),
            0.25 * (1.0 + 2.0 * C[..., 1, 1] - tr),
            0.25 * (1.0 + 2.0 * C[..., 2, 2] - tr),
        ),
        axis=-1,
    )
    k = np.argmax(cand, axis=-1)
    qk = np.sqrt(np.take_along_axis(cand, k[..., None], -1))[..., 0]
    d = np.stack(
        (
            qk,
            C[..., 1, 2] - C[..., 2, 1],
            C[..., 2, 0] - C[..., 0, 2],
            C[..., 0, 1] - C[..., 1, 0],
            C[..., 0, 1] + C[..., 1, 0],
            C[..., 2, 0] + C[..., 0, 2],
            C[..., 1, 2] + C[..., 2, 1],
        ),
        axis=-1,
    )
    d[..., 1:] = 0.25 * d[..., 1:] / qk[..., None]
    q = np.take_along_axis(d, _QUAT_PERM[k], -1)
    return q * np.where(q[..., :1] < 0.0, -1.0, 1.0)


def dcm_to_mrp(C: np.ndarray) -> np.ndarray:
    """Short-set MRPs (``|sigma| <= 1``) of a DCM."""
    q = dcm_to_quaternion(C)
    return q[..., 1:] / (1.0 + q[..., :1])


def mrp_shadow(sigma: np.ndarray) -> np.ndarray:
    """Map MRPs to the short set: ``sigma -> -sigma / |sigma|^2`` where ``|sigma| > 1``."""
    s2 = np.sum(sigma * sigma, axis=-1, keepdims=True)
    return np.where(s2 > 1.0, -sigma / np.maximum(s2, 1e-300), sigma)


def mrp_rate(sigma: np.ndarray, omega_B: np.ndarray) -> np.ndarray:
    """[1/s] MRP kinematics ``d(sigma)/dt = B(sigma) omega / 4`` (S&J eq. 3.155)."""
    s2 = np.sum(sigma * sigma, axis=-1, keepdims=True)
    sw = np.sum(sigma * omega_B, axis=-1, keepdims=True)
    return 0.25 * ((1.0 - s2) * omega_B + 2.0 * cross(sigma, omega_B) + 2.0 * sigma * sw)


def dcm_to_rpy(C: np.ndarray) -> np.ndarray:
    """[rad] ``(roll, pitch, yaw)`` of the 3-2-1 sequence, ``[BN] = R1(roll) R2(pitch) R3(yaw)``."""
    yaw = np.arctan2(C[..., 0, 1], C[..., 0, 0])
    pitch = -np.arcsin(np.clip(C[..., 0, 2], -1.0, 1.0))
    roll = np.arctan2(C[..., 1, 2], C[..., 2, 2])
    return np.stack((roll, pitch, yaw), axis=-1)


def random_dcm(rng: np.random.Generator) -> np.ndarray:
    """A uniformly distributed attitude (normalised Gaussian quaternion)."""
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    q0, q1, q2, q3 = q
    return np.array(
        [
            [q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3, 2 * (q1 * q2 + q0 * q3), 2 * (q1 * q3 - q0 * q2)],
            [2 * (q1 * q2 - q0 * q3), q0 * q0 - q1 * q1 + q2 * q2 - q3 * q3, 2 * (q2 * q3 + q0 * q1)],
            [2 * (q1 * q3 + q0 * q2), 2 * (q2 * q3 - q0 * q1), q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3],
        ]
    )


def gravity_gradient_torque(r_B: np.ndarray, inertia_diag: np.ndarray) -> np.ndarray:
    """[N*m] Gravity-gradient torque ``3 mu / r^3 r_hat x (I r_hat)`` (S&J eq. 4.120)."""
    r2 = np.sum(r_B * r_B, axis=-1, keepdims=True)
    r_hat = r_B / np.sqrt(r2)
    return (3.0 * MU_EARTH / (r2 * np.sqrt(r2))) * cross(r_hat, inertia_diag * r_hat)


def slew_axis_angle(u_B: np.ndarray, target_B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eigenaxis and angle [rad] of the smallest frame rotation that turns body vector ``u_B``
    onto the direction ``target_B`` (both unit, body components). Antiparallel inputs get an
    axis perpendicular to ``u_B``."""
    axis = cross(u_B, target_B)
    s = np.linalg.norm(axis, axis=-1)
    c = np.sum(u_B * target_B, axis=-1)
    angle = np.arctan2(s, c)
    fallback = cross(u_B, np.where(np.abs(u_B[..., :1]) < 0.9, [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]))
    use = (s < 1e-12)[..., None]
    axis = np.where(use, fallback, axis)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    return axis, angle


def dcm_error_axis_angle(C_err: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Principal axis and angle [rad] of a DCM (the passive rotation ``C = R(e, phi)``)."""
    q = dcm_to_quaternion(C_err)
    v = q[..., 1:]
    s = np.linalg.norm(v, axis=-1)
    angle = 2.0 * np.arctan2(s, q[..., 0])
    axis = np.where((s > 1e-15)[..., None], v / np.maximum(s, 1e-300)[..., None], [1.0, 0, 0])
    return axis, angle


def quaternion_to_dcm(q: np.ndarray) -> np.ndarray:
    """DCM of a quaternion (scalar first; S&J eq. 3.98)."""
    q0, q1, q2, q3 = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0] = q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3
    out[..., 0, 1] = 2 * (q1 * q2 + q0 * q3)
    out[..., 0, 2] = 2 * (q1 * q3 - q0 * q2)
    out[..., 1, 0] = 2 * (q1 * q2 - q0 * q3)
    out[..., 1, 1] = q0 * q0 - q1 * q1 + q2 * q2 - q3 * q3
    out[..., 1, 2] = 2 * (q2 * q3 + q0 * q1)
    out[..., 2, 0] = 2 * (q1 * q3 + q0 * q2)
    out[..., 2, 1] = 2 * (q2 * q3 - q0 * q1)
    out[..., 2, 2] = q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3
    return out


def quaternion_compose(q_FB: np.ndarray, q_BN: np.ndarray) -> np.ndarray:
    """Quaternion of ``[FN] = [FB][BN]`` (S&J eq. 3.105)."""
    a0, a1, a2, a3 = q_FB[..., 0], q_FB[..., 1], q_FB[..., 2], q_FB[..., 3]
    b0, b1, b2, b3 = q_BN[..., 0], q_BN[..., 1], q_BN[..., 2], q_BN[..., 3]
    out = np.empty(np.broadcast_shapes(q_FB.shape, q_BN.shape))
    out[..., 0] = a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3
    out[..., 1] = a1 * b0 + a0 * b1 + a3 * b2 - a2 * b3
    out[..., 2] = a2 * b0 - a3 * b1 + a0 * b2 + a1 * b3
    out[..., 3] = a3 * b0 + a2 * b1 - a1 * b2 + a0 * b3
    return out


def nadir_dcm(r_N: np.ndarray, v_N: np.ndarray) -> np.ndarray:
    """``[BN]`` of the nadir frame: +z to nadir, +x along track, +y against the orbit normal."""
    z = -r_N / np.linalg.norm(r_N, axis=-1, keepdims=True)
    y = cross(z, v_N)
    y = y / np.linalg.norm(y, axis=-1, keepdims=True)
    x = cross(y, z)
    return np.stack((x, y, z), axis=-2)
