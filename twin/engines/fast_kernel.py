"""The fast fidelity's decision interval compiled with numba: one copy at a time, scalar math.

The equations and their order of operations are those of the numpy path in :mod:`twin.engines.native`
(``NativeEngine._advance_fast`` and the environment sampling of ``NativeEngine.advance``), which
stays the reference and the fallback when numba is not installed. The two agree to rounding:
the numpy path evaluates ``tan``, ``arcsin``, ``arctan2`` and ``**`` with numpy's SIMD loops and
small products with BLAS, this kernel with the C library and plain loops, so single results
differ in the last bit or two (tests pin the agreement over one interval and short rollouts).
Rollouts that mix drift and control amplify any such difference (the dynamics are chaotic), as
they do between a single env and a vector env on the numpy path.

One difference is deliberate: a drift substep makes exactly the split steps its own copy
needs. (The numpy path runs as many as the busiest copy of the batch and gives the others
zero-length ones, which leaves them unchanged up to rounding.) So every copy of a batch gives
bit for bit what a single env gives.

Everything is compiled on first use and cached next to this file (``cache=True``).
"""

from __future__ import annotations

import math

import numpy as np

from schemas.orbit import MU_EARTH, R_EARTH
from twin.physics.battery import charge_acceptance_W
from twin.physics.environment import (
    AU_M,
    IGRF_G10_T,
    IGRF_G11_T,
    IGRF_H11_T,
    SOLAR_FLUX_1AU,
)
from twin.physics.orbit import eccentric_anomaly, mean_to_osculating_raw
from twin.state import ALTITUDE_LOW, BATTERY_DEPLETED, WHEEL_SPEED_LIMIT

try:
    import numba
except ImportError:  # pragma: no cover - the numpy path in twin.engines.native runs instead
    numba = None

_DEG = np.pi / 180.0
_TWO_PI = 2.0 * np.pi


def available() -> bool:
    """True when numba is installed, so the kernel can run compiled."""
    return numba is not None


def _jit(fn):
    if numba is None:
        return fn
    return numba.njit(cache=True, error_model="numpy")(fn)


_acceptance = _jit(charge_acceptance_W)


# ------------------------------------------------------------------------------ environment
@_jit
def _two_body(a, e, i, raan, argp, E, out_r, out_v):
    """Position and velocity of classical elements at eccentric anomaly ``E``
    (``twin.physics.orbit.state_from_elements`` for one state)."""
    eta = math.sqrt(1.0 - e * e)
    cE, sE = math.cos(E), math.sin(E)
    r_mag = a * (1.0 - e * cE)
    x, y = a * (cE - e), a * eta * sE
    k = math.sqrt(MU_EARTH * a) / r_mag
    vx, vy = -k * sE, k * eta * cE
    cO, sO, ci, si = math.cos(raan), math.sin(raan), math.cos(i), math.sin(i)
    cw, sw = math.cos(argp), math.sin(argp)
    p0, p1, p2 = cO * cw - sO * sw * ci, sO * cw + cO * sw * ci, sw * si
    q0, q1, q2 = -cO * sw - sO * cw * ci, -sO * sw + cO * cw * ci, cw * si
    out_r[0], out_r[1], out_r[2] = x * p0 + y * q0, x * p1 + y * q1, x * p2 + y * q2
    out_v[0], out_v[1], out_v[2] = vx * p0 + vy * q0, vx * p1 + vy * q1, vx * p2 + vy * q2


@_jit
def _orbit_state(orbit, M0, t, out_r, out_v):
    """Osculating position and velocity at ``t`` (``twin.physics.orbit.OrbitModel.state``).

    ``orbit``: mean a, e, i, raan, argp at the epoch, raan rate, argp rate, mean motion, J2 of
    the short-period terms (0: two-body).
    """
    a, e, i = orbit[0], orbit[1], orbit[2]
    M = M0 + orbit[7] * t
    raan = orbit[3] + orbit[5] * t
    argp = orbit[4] + orbit[6] * t
    if orbit[8] != 0.0:
        a, e, i, raan, argp, M, E = mean_to_osculating_raw(a, e, i, raan, argp, M, orbit[8])
    else:
        E = eccentric_anomaly(M, e)
    _two_body(a, e, i, raan, argp, E, out_r, out_v)


@_jit
def _mean_state(orbit, M0, t, out_r, out_v):
    """Mean-element position and its rate at ``t`` (``OrbitModel.mean_state``)."""
    a, e = orbit[0], orbit[1]
    M = M0 + orbit[7] * t
    raan = orbit[3] + orbit[5] * t
    argp = orbit[4] + orbit[6] * t
    E = M if e == 0.0 else eccentric_anomaly(M, e)  # the same value: Newton stays at M
    _two_body(a, e, orbit[2], raan, argp, E, out_r, out_v)
    r0, r1, r2 = out_r[0], out_r[1], out_r[2]
    h0 = r1 * out_v[2] - r2 * out_v[1]
    h1 = r2 * out_v[0] - r0 * out_v[2]
    h2 = r0 * out_v[1] - r1 * out_v[0]
    hn = math.sqrt(h0 * h0 + h1 * h1 + h2 * h2)
    h0, h1, h2 = h0 / hn, h1 / hn, h2 / hn
    scale = orbit[7] / math.sqrt(MU_EARTH / (a * a * a))
    out_v[0] = out_v[0] * scale + orbit[5] * -r1 + orbit[6] * (h1 * r2 - h2 * r1)
    out_v[1] = out_v[1] * scale + orbit[5] * r0 + orbit[6] * (h2 * r0 - h0 * r2)
    out_v[2] = out_v[2] * scale + orbit[6] * (h0 * r1 - h1 * r0)


@_jit
def _interval_orbit(orbit, M0, t0, offsets, nodes, segment, x, node_D, node_Dd, tmp_r, tmp_v,
                    env_r, env_v):
    """Every sample's state of one interval (``OrbitModel.interval_states`` for one copy)."""
    n_s = len(offsets)
    for k in range(n_s):
        _mean_state(orbit, M0, t0 + offsets[k], env_r[k], env_v[k])
    if orbit[8] == 0.0:
        return
    for j in range(len(nodes)):
        _orbit_state(orbit, M0, t0 + nodes[j], node_D[j], node_Dd[j])
        _mean_state(orbit, M0, t0 + nodes[j], tmp_r, tmp_v)
        for c in range(3):
            node_D[j, c] -= tmp_r[c]
            node_Dd[j, c] -= tmp_v[c]
    for k in range(n_s):
        j = segment[k]
        h = nodes[j + 1] - nodes[j]
        s = x[k]
        s2 = s * s
        s3 = s2 * s
        h00, h10, h01, h11 = 2 * s3 - 3 * s2 + 1, s3 - 2 * s2 + s, 3 * s2 - 2 * s3, s3 - s2
        d00, d10, d01, d11 = 6 * s2 - 6 * s, 3 * s2 - 4 * s + 1, 6 * s - 6 * s2, 3 * s2 - 2 * s
        for c in range(3):
            D0, D1, Dd0, Dd1 = node_D[j, c], node_D[j + 1, c], node_Dd[j, c], node_Dd[j + 1, c]
            env_r[k, c] += h00 * D0 + h10 * h * Dd0 + h01 * D1 + h11 * h * Dd1
            env_v[k, c] += (d00 * D0 + d01 * D1) / h + d10 * Dd0 + d11 * Dd1


@_jit
def _sun(tj, out_sun):
    """Unit Sun direction into ``out_sun``; returns the Sun distance [m]
    (``twin.physics.environment.sun_direction_N``)."""
    n = tj / 86400.0
    L = (280.460 + 0.9856474 * n) * _DEG
    g = (357.528 + 0.9856003 * n) * _DEG
    lam = (L + (1.915 * math.sin(g) + 0.020 * math.sin(2.0 * g)) * _DEG
           - 1.396971 * n / 36525.0 * _DEG)
    eps = (23.439 - 4.0e-7 * n) * _DEG
    dist_au = 1.00014 - 0.01671 * math.cos(g) - 0.00014 * math.cos(2.0 * g)
    s = math.sin(lam)
    out_sun[0] = math.cos(lam)
    out_sun[1] = math.cos(eps) * s
    out_sun[2] = math.sin(eps) * s
    return dist_au * AU_M


@_jit
def _magnetic_field(r, tj, out_B):
    """Tilted-dipole field at ``r`` (``twin.physics.environment.magnetic_field_N``)."""
    d = tj / 86400.0
    th = ((280.46061837 + 360.98564736629 * d) * _DEG) % _TWO_PI
    c, s = math.cos(th), math.sin(th)
    m0 = c * IGRF_G11_T - s * IGRF_H11_T
    m1 = s * IGRF_G11_T + c * IGRF_H11_T
    m2 = IGRF_G10_T
    r2 = r[0] * r[0] + r[1] * r[1] + r[2] * r[2]
    rr = math.sqrt(r2)
    x, y, z = r[0] / rr, r[1] / rr, r[2] / rr
    k = (R_EARTH / rr) ** 3
    dot3 = 3.0 * (m0 * x + m1 * y + m2 * z)
    out_B[0] = k * (dot3 * x - m0)
    out_B[1] = k * (dot3 * y - m1)
    out_B[2] = k * (dot3 * z - m2)


# --------------------------------------------------------------------------- small algebra
@_jit
def _matvec(M, v, out):
    for i in range(3):
        out[i] = M[i, 0] * v[0] + M[i, 1] * v[1] + M[i, 2] * v[2]


@_jit
def _matTvec(M, v, out):
    for i in range(3):
        out[i] = M[0, i] * v[0] + M[1, i] * v[1] + M[2, i] * v[2]


@_jit
def _matmul(A, B, out):
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]


@_jit
def _cross(a, b, out):
    x = a[1] * b[2] - a[2] * b[1]
    y = a[2] * b[0] - a[0] * b[2]
    z = a[0] * b[1] - a[1] * b[0]
    out[0], out[1], out[2] = x, y, z


@_jit
def _dcm_to_quaternion(C, q):
    """Sheppard's method, ``q0 >= 0`` (``twin.physics.attitude.dcm_to_quaternion``)."""
    tr = C[0, 0] + C[1, 1] + C[2, 2]
    c0 = 0.25 * (1.0 + tr)
    c1 = 0.25 * (1.0 + 2.0 * C[0, 0] - tr)
    c2 = 0.25 * (1.0 + 2.0 * C[1, 1] - tr)
    c3 = 0.25 * (1.0 + 2.0 * C[2, 2] - tr)
    k, best = 0, c0
    if c1 > best:
        k, best = 1, c1
    if c2 > best:
        k, best = 2, c2
    if c3 > best:
        k, best = 3, c3
    qk = math.sqrt(best)
    d01 = 0.25 * (C[1, 2] - C[2, 1]) / qk
    d02 = 0.25 * (C[2, 0] - C[0, 2]) / qk
    d03 = 0.25 * (C[0, 1] - C[1, 0]) / qk
    d12 = 0.25 * (C[0, 1] + C[1, 0]) / qk
    d31 = 0.25 * (C[2, 0] + C[0, 2]) / qk
    d23 = 0.25 * (C[1, 2] + C[2, 1]) / qk
    if k == 0:
        q[0], q[1], q[2], q[3] = qk, d01, d02, d03
    elif k == 1:
        q[0], q[1], q[2], q[3] = d01, qk, d12, d31
    elif k == 2:
        q[0], q[1], q[2], q[3] = d02, d12, qk, d23
    else:
        q[0], q[1], q[2], q[3] = d03, d31, d23, qk
    if q[0] < 0.0:
        for i in range(4):
            q[i] = -q[i]


@_jit
def _quaternion_to_dcm(q, C):
    q0, q1, q2, q3 = q[0], q[1], q[2], q[3]
    C[0, 0] = q0 * q0 + q1 * q1 - q2 * q2 - q3 * q3
    C[0, 1] = 2 * (q1 * q2 + q0 * q3)
    C[0, 2] = 2 * (q1 * q3 - q0 * q2)
    C[1, 0] = 2 * (q1 * q2 - q0 * q3)
    C[1, 1] = q0 * q0 - q1 * q1 + q2 * q2 - q3 * q3
    C[1, 2] = 2 * (q2 * q3 + q0 * q1)
    C[2, 0] = 2 * (q1 * q3 + q0 * q2)
    C[2, 1] = 2 * (q2 * q3 - q0 * q1)
    C[2, 2] = q0 * q0 - q1 * q1 - q2 * q2 + q3 * q3


# ------------------------------------------------------------------------ flight software
@_jit
def _guide(BN, hold, pointing, panel, sun_N, r_N, v_N, rate, dt, K, P, decay,
           BN_new, omega_new, w3):
    """Slew at rate then hold (``NativeEngine._guide`` for one copy); returns the angle turned.

    ``w3`` is scratch of shape (8, 3, 3).
    """
    sun_B = w3[0, 0]
    axis = w3[0, 1]
    tmp = w3[0, 2]
    _matvec(BN, sun_N, sun_B)
    # slew_axis_angle(panel, sun_B)
    _cross(panel, sun_B, axis)
    s = math.sqrt(axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2])
    c = panel[0] * sun_B[0] + panel[1] * sun_B[1] + panel[2] * sun_B[2]
    angle = math.atan2(s, c)
    if s < 1e-12:
        if abs(panel[0]) < 0.9:
            tmp[0], tmp[1], tmp[2] = 1.0, 0.0, 0.0
        else:
            tmp[0], tmp[1], tmp[2] = 0.0, 1.0, 0.0
        _cross(panel, tmp, axis)
    na = math.sqrt(axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2])
    for i in range(3):
        axis[i] = axis[i] / na
    ref0 = ref1 = ref2 = 0.0
    if pointing == 2 or pointing == 3:
        C_t = w3[1]
        if pointing == 2:  # nadir_dcm(r_N, v_N)
            rn = math.sqrt(r_N[0] * r_N[0] + r_N[1] * r_N[1] + r_N[2] * r_N[2])
            z = w3[2, 0]
            y = w3[2, 1]
            x = w3[2, 2]
            for i in range(3):
                z[i] = -r_N[i] / rn
            _cross(z, v_N, y)
            yn = math.sqrt(y[0] * y[0] + y[1] * y[1] + y[2] * y[2])
            for i in range(3):
                y[i] = y[i] / yn
            _cross(y, z, x)
            for i in range(3):
                C_t[0, i], C_t[1, i], C_t[2, i] = x[i], y[i], z[i]
        else:
            C_t[:, :] = hold
        BNT = w3[3]
        for i in range(3):
            for j in range(3):
                BNT[i, j] = BN[j, i]
        C_err = w3[4]
        _matmul(C_t, BNT, C_err)
        q = w3[5, 0]
        _dcm_to_quaternion(C_err, q)  # dcm_error_axis_angle
        sv = math.sqrt(q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
        angle = 2.0 * math.atan2(sv, q[0])
        if sv > 1e-15:
            den = max(sv, 1e-300)
            axis[0], axis[1], axis[2] = q[1] / den, q[2] / den, q[3] / den
        else:
            axis[0], axis[1], axis[2] = 1.0, 0.0, 0.0
        if pointing == 2:
            r2 = r_N[0] * r_N[0] + r_N[1] * r_N[1] + r_N[2] * r_N[2]
            _cross(r_N, v_N, tmp)
            for i in range(3):
                tmp[i] = tmp[i] / r2
            wB = w3[5, 1]
            _matvec(C_t, tmp, wB)
            ref0, ref1, ref2 = wB[0], wB[1], wB[2]
    left = 4.0 * math.asin(math.sin(angle / 4.0) * decay)
    step = min(angle - left, rate * dt)
    # frame_rotation(axis, step) @ BN
    cs, sn = math.cos(step), math.sin(step)
    R = w3[6]
    e0, e1, e2 = axis[0], axis[1], axis[2]
    for i in range(3):
        for j in range(3):
            R[i, j] = (1.0 - cs) * (axis[i] * axis[j])
        R[i, i] = cs + R[i, i]
    R[0, 1] = R[0, 1] - sn * -e2
    R[0, 2] = R[0, 2] - sn * e1
    R[1, 0] = R[1, 0] - sn * e2
    R[1, 2] = R[1, 2] - sn * -e0
    R[2, 0] = R[2, 0] - sn * -e1
    R[2, 1] = R[2, 1] - sn * e0
    _matmul(R, BN, BN_new)
    rest = angle - step
    w = min(K / P * math.tan(rest / 4.0), rate)
    omega_new[0] = w * axis[0] + ref0
    omega_new[1] = w * axis[1] + ref1
    omega_new[2] = w * axis[2] + ref2
    return step


@_jit
def _drift(BN, omega, Omega, h_w, tau, dt, J, sJ, det, wheel_axes, max_angle, max_splits,
           BN_new, omega_new, Omega_new, w1):
    """Free gyrostat over ``dt`` (``NativeEngine._drift`` for one copy); ``w1`` scratch (8, 4)."""
    om = w1[0, :3]
    for k in range(3):
        om[k] = omega[k] + tau[k] * (dt / J[k])
    big = max(abs(om[0]), abs(om[1]), abs(om[2]))
    splits = min(max(np.ceil(big * dt / max_angle), 1.0), max_splits)
    h = dt / splits
    q = w1[1]
    _dcm_to_quaternion(BN, q)
    u = w1[2, :3]
    z = w1[3, :3]
    dq = w1[4]
    qn = w1[5]
    for _ in range(int(splits)):
        for k in range(3):
            u[k] = sJ[k] * (J[k] * om[k] + h_w[k]) / det
            z[k] = sJ[k] * om[k]
        un = max(math.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2]), 1e-300)
        uh0, uh1, uh2 = u[0] / un, u[1] / un, u[2] / un
        zu = uh0 * z[0] + uh1 * z[1] + uh2 * z[2]
        zp0, zp1, zp2 = zu * uh0, zu * uh1, zu * uh2
        zq0, zq1, zq2 = z[0] - zp0, z[1] - zp1, z[2] - zp2
        uz0 = uh1 * z[2] - uh2 * z[1]
        uz1 = uh2 * z[0] - uh0 * z[2]
        uz2 = uh0 * z[1] - uh1 * z[0]
        a = un * h
        ca, sa = math.cos(a), math.sin(a)
        th0 = (h * zp0 + (sa * zq0 + (1.0 - ca) * uz0) / un) / sJ[0]
        th1 = (h * zp1 + (sa * zq1 + (1.0 - ca) * uz1) / un) / sJ[1]
        th2 = (h * zp2 + (sa * zq2 + (1.0 - ca) * uz2) / un) / sJ[2]
        om[0] = (zp0 + ca * zq0 + sa * uz0) / sJ[0]
        om[1] = (zp1 + ca * zq1 + sa * uz1) / sJ[1]
        om[2] = (zp2 + ca * zq2 + sa * uz2) / sJ[2]
        ang = math.sqrt(th0 * th0 + th1 * th1 + th2 * th2)
        sc = math.sin(0.5 * ang) / max(ang, 1e-300)
        dq[0], dq[1], dq[2], dq[3] = math.cos(0.5 * ang), th0 * sc, th1 * sc, th2 * sc
        # quaternion_compose(dq, q)
        a0, a1, a2, a3 = dq[0], dq[1], dq[2], dq[3]
        b0, b1, b2, b3 = q[0], q[1], q[2], q[3]
        qn[0] = a0 * b0 - a1 * b1 - a2 * b2 - a3 * b3
        qn[1] = a1 * b0 + a0 * b1 + a3 * b2 - a2 * b3
        qn[2] = a2 * b0 - a3 * b1 + a0 * b2 + a1 * b3
        qn[3] = a3 * b0 + a2 * b1 - a1 * b2 + a0 * b3
        q[:] = qn
    norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    for k in range(4):
        q[k] = q[k] / norm
    _quaternion_to_dcm(q, BN_new)
    for k in range(3):
        omega_new[k] = om[k]
    d0, d1, d2 = om[0] - omega[0], om[1] - omega[1], om[2] - omega[2]
    for w in range(len(Omega)):
        Omega_new[w] = Omega[w] - (d0 * wheel_axes[w, 0] + d1 * wheel_axes[w, 1]
                                   + d2 * wheel_axes[w, 2])


@_jit
def _turn(C, theta, R, out):
    """``C <- frame_rotation(theta / |theta|, |theta|) @ C`` in place: the body turned by the
    rotation vector ``theta`` (NativeEngine._lock_dead_wheels)."""
    angle = math.sqrt(theta[0] * theta[0] + theta[1] * theta[1] + theta[2] * theta[2])
    if angle == 0.0:
        return
    e0, e1, e2 = theta[0] / angle, theta[1] / angle, theta[2] / angle
    cs, sn = math.cos(angle), math.sin(angle)
    R[0, 0] = cs + (1.0 - cs) * e0 * e0
    R[0, 1] = (1.0 - cs) * e0 * e1 + sn * e2
    R[0, 2] = (1.0 - cs) * e0 * e2 - sn * e1
    R[1, 0] = (1.0 - cs) * e1 * e0 - sn * e2
    R[1, 1] = cs + (1.0 - cs) * e1 * e1
    R[1, 2] = (1.0 - cs) * e1 * e2 + sn * e0
    R[2, 0] = (1.0 - cs) * e2 * e0 + sn * e1
    R[2, 1] = (1.0 - cs) * e2 * e1 - sn * e0
    R[2, 2] = cs + (1.0 - cs) * e2 * e2
    _matmul(R, C, out)
    C[:, :] = out


@_jit
def _panel_power(sun_B, normals, gain):
    total = 0.0
    for p in range(len(gain)):
        cos = sun_B[0] * normals[p, 0] + sun_B[1] * normals[p, 1] + sun_B[2] * normals[p, 2]
        total += max(cos, 0.0) * gain[p]
    return total


# ------------------------------------------------------------------------------- interval
@_jit
def advance_fast(  # noqa: PLR0913, PLR0912, PLR0915 - one flat kernel, arguments as NativeEngine holds them
    action, t_s, start_offset_s, M0_rad, BN, hold_BN, omega_B, wheel_speeds, charge_J,
    battery_power_W, r_N, v_N, sun_N, sunlit, B_N, last_action,
    failure, failure_time_s, magnetorquer_energy_J, slew_angle_rad, wheel_since_s,
    orbit, epoch_j2000_s, min_radius_m, offsets, k_sub, m_samples, interval_s,
    action_kind, action_pointing, action_panel, action_slew_rate,
    J, constant_torque, gravity_gradient, residual_dipole, residual_dipole_on,
    wheel_G, wheel_pinv, wheel_axes, wheel_max_speed, half_Js_over_eff, wheel_base_W,
    panel_normals, panel_gain, has_rods, rod_axes, rod_pinv, rod_max, rod_power,
    thruster_torque_max, thruster_power, desat_gain,
    K, P, mrp_decay, capacity_J, eta_charge, eta_discharge,
    load_base, load_adcs, load_payload, load_desat, drift_max_angle, drift_max_splits,
    wheel_hold_s, orbit_nodes, sample_segment, sample_x,
    inertia_c, torque_c, dipole_c, gain_c, capacity_c, wheel_live_c, rod_live_c,
    soc_curve, ocv_curve, resistance_ohm, charge_voltage_V, charge_current_A, resistance_c,
):
    """Hold ``action[i]`` on every copy ``i`` for one decision interval, in place.

    The state arrays are a :class:`~twin.state.BatchState`'s, the outcome arrays a
    :class:`~twin.engines.base.StepOutcome`'s (zero / NaN on entry), ``wheel_since_s`` the
    wheel rule's clocks (:class:`~twin.engines.wheel_rule.WheelHold`); the rest is the plant,
    and last each copy's drawn spacecraft (``*_c``, :class:`~twin.uncertainty.Perturbation`:
    inertia, constant torque, residual dipole, panel gains, capacity, working wheels and rods)
    in place of the plant's ``J``, ``constant_torque``, ``residual_dipole``, ``panel_gain`` and
    ``capacity_J``; after them the battery's CC-CV charging (:mod:`twin.physics.battery`:
    its curve, resistance, limits and each copy's resistance scale ``resistance_c``).
    """
    n = len(t_s)
    n_w = wheel_speeds.shape[1]
    n_s = len(offsets)  # K samples and the interval's end
    dt = interval_s / k_sub
    node_D = np.empty((len(orbit_nodes), 3))
    node_Dd = np.empty((len(orbit_nodes), 3))
    tmp_r = np.empty(3)
    tmp_v = np.empty(3)
    env_r = np.empty((n_s, 3))
    env_v = np.empty((n_s, 3))
    env_sun = np.empty((n_s, 3))
    env_flux = np.empty(n_s)
    env_lit = np.empty(n_s)
    env_tj = np.empty(n_s)
    B_sub = np.empty(3)
    vec = np.empty((8, 3))
    h_w = vec[0]
    tau = vec[1]
    omega_c = vec[2]
    Hv = vec[3]
    H_N = vec[4]
    hw_c = vec[5]
    B_B = vec[6]
    tmp = vec[7]
    BN_new = np.empty((3, 3))
    omega_new = np.empty(3)
    Omega_new = np.empty(n_w)
    w3 = np.empty((8, 3, 3))
    w1 = np.empty((8, 4))
    for i in range(n):
        J = inertia_c[i]
        sJ = np.sqrt(J)
        det = math.sqrt(J[0] * J[1] * J[2])
        constant_torque = torque_c[i]
        residual_dipole = dipole_c[i]
        panel_gain = gain_c[i]
        capacity_J = capacity_c[i]
        a = action[i]
        kind = action_kind[a]
        pointing = action_pointing[a]
        panel = panel_normals[action_panel[a]]
        rate = action_slew_rate[a]
        if a != last_action[i]:
            hold_BN[i] = BN[i]
        # The environment at every sample of the interval (the last one is its end).
        t0 = start_offset_s[i] + t_s[i]
        low = False
        _interval_orbit(orbit, M0_rad[i], t0, offsets, orbit_nodes, sample_segment, sample_x,
                        node_D, node_Dd, tmp_r, tmp_v, env_r, env_v)
        for k in range(n_s):
            t = t0 + offsets[k]
            tj = epoch_j2000_s + t
            env_tj[k] = tj
            dist = _sun(tj, env_sun[k])
            env_flux[k] = SOLAR_FLUX_1AU * (AU_M / dist) ** 2
            r = env_r[k]
            s = env_sun[k]
            along = r[0] * s[0] + r[1] * s[1] + r[2] * s[2]
            rr = r[0] * r[0] + r[1] * r[1] + r[2] * r[2]
            perp2 = rr - along * along
            env_lit[k] = 1.0 if (along > 0.0) or (perp2 > R_EARTH * R_EARTH) else 0.0
            if not low and math.sqrt(rr) < min_radius_m:
                low = True
                failure[i] = ALTITUDE_LOW
                failure_time_s[i] = t_s[i] + offsets[k]
        loads = (
            load_base + wheel_base_W + (load_adcs if kind != 0 else 0.0)
            + (load_payload if kind == 3 else 0.0) + (load_desat if kind == 2 else 0.0)
        )
        half = m_samples // 2
        _matvec(BN[i], env_sun[half], tmp)
        gen_prev = _panel_power(tmp, panel_normals, panel_gain)
        for j in range(k_sub):
            jm = j * m_samples + half
            r_j, v_j, sun_j = env_r[jm], env_v[jm], env_sun[jm]
            _magnetic_field(r_j, env_tj[jm], B_sub)
            lit_sum = 0.0
            for k in range(j * m_samples, (j + 1) * m_samples):
                lit_sum += env_lit[k]
            lit_frac = lit_sum / m_samples
            BNi, omega, Omega = BN[i], omega_B[i], wheel_speeds[i]
            for k in range(3):
                h_w[k] = 0.0
                for w in range(n_w):
                    h_w[k] += Omega[w] * wheel_G[k, w]
            # NativeEngine._disturbance
            for k in range(3):
                tau[k] = constant_torque[k]
            if gravity_gradient:
                _matvec(BNi, r_j, tmp)
                r2 = tmp[0] * tmp[0] + tmp[1] * tmp[1] + tmp[2] * tmp[2]
                rn = math.sqrt(r2)
                x, y, z = tmp[0] / rn, tmp[1] / rn, tmp[2] / rn
                coef = 3.0 * MU_EARTH / (r2 * math.sqrt(r2))
                Jx, Jy, Jz = J[0] * x, J[1] * y, J[2] * z
                tau[0] = tau[0] + coef * (y * Jz - z * Jy)
                tau[1] = tau[1] + coef * (z * Jx - x * Jz)
                tau[2] = tau[2] + coef * (x * Jy - y * Jx)
            if residual_dipole_on:
                _matvec(BNi, B_sub, tmp)
                m0, m1, m2 = residual_dipole[0], residual_dipole[1], residual_dipole[2]
                tau[0] = tau[0] + (m1 * tmp[2] - m2 * tmp[1])
                tau[1] = tau[1] + (m2 * tmp[0] - m0 * tmp[2])
                tau[2] = tau[2] + (m0 * tmp[1] - m1 * tmp[0])
            mtq_W = 0.0
            if kind == 0:
                _drift(BNi, omega, Omega, h_w, tau, dt, J, sJ, det, wheel_axes,
                       drift_max_angle, drift_max_splits, BN_new, omega_new, Omega_new, w1)
            else:
                slew_angle_rad[i] += _guide(
                    BNi, hold_BN[i], pointing, panel, sun_j, r_j, v_j, rate, dt, K, P,
                    mrp_decay, BN_new, omega_c, w3,
                )
                for k in range(3):
                    Hv[k] = J[k] * omega[k] + h_w[k] + tau[k] * dt
                _matTvec(BNi, Hv, H_N)
                _matvec(BN_new, H_N, hw_c)
                for k in range(3):
                    hw_c[k] = hw_c[k] - J[k] * omega_c[k]
                if kind == 2:
                    _matvec(BN_new, B_sub, B_B)
                    if has_rods:  # magnetorquer_dipoles, _torque, _power
                        b2 = B_B[0] * B_B[0] + B_B[1] * B_B[1] + B_B[2] * B_B[2]
                        bd = max(b2, 1e-30)
                        _cross(hw_c, B_B, tmp)
                        m0 = desat_gain * tmp[0] / bd
                        m1 = desat_gain * tmp[1] / bd
                        m2 = desat_gain * tmp[2] / bd
                        mx = my = mz = 0.0
                        for k in range(len(rod_max)):
                            d = m0 * rod_pinv[k, 0] + m1 * rod_pinv[k, 1] + m2 * rod_pinv[k, 2]
                            d = min(max(d, -rod_max[k]), rod_max[k]) * rod_live_c[i, k]
                            mtq_W += abs(d) / rod_max[k] * rod_power[k]
                            mx += d * rod_axes[k, 0]
                            my += d * rod_axes[k, 1]
                            mz += d * rod_axes[k, 2]
                        t0x = my * B_B[2] - mz * B_B[1]
                        t0y = mz * B_B[0] - mx * B_B[2]
                        t0z = mx * B_B[1] - my * B_B[0]
                        hw_c[0] = hw_c[0] + t0x * dt
                        hw_c[1] = hw_c[1] + t0y * dt
                        hw_c[2] = hw_c[2] + t0z * dt
                    else:  # thruster_torque
                        duty = 0.0
                        for k in range(3):
                            tk = min(max(-desat_gain * hw_c[k], -thruster_torque_max[k]),
                                     thruster_torque_max[k])
                            duty = max(duty, abs(tk) / max(thruster_torque_max[k], 1e-30))
                            hw_c[k] = hw_c[k] + tk * dt
                        mtq_W = duty * thruster_power
                for k in range(3):
                    hw_c[k] = hw_c[k] - h_w[k]
                for w in range(n_w):
                    Omega_new[w] = Omega[w] + (hw_c[0] * wheel_pinv[w, 0]
                                               + hw_c[1] * wheel_pinv[w, 1]
                                               + hw_c[2] * wheel_pinv[w, 2])
                omega_new[:] = omega_c
                # NativeEngine._cut_off: a wheel at its limit takes up no more momentum.
                for w in range(n_w):
                    dO = Omega_new[w] - Omega[w]
                    if abs(Omega[w]) >= wheel_max_speed[w] and Omega[w] * dO > 0.0:
                        Omega_new[w] = Omega[w]
                        for k in range(3):
                            omega_new[k] += wheel_G[k, w] * dO / J[k]
            # NativeEngine._lock_dead_wheels: a stopped wheel keeps its speed; the body
            # keeps the momentum and turns with it.
            dead = False
            for k in range(3):
                tmp[k] = 0.0
            for w in range(n_w):
                if wheel_live_c[i, w] < 1.0:
                    dead = True
                    dO = Omega_new[w] - Omega[w]
                    Omega_new[w] = Omega[w]
                    for k in range(3):
                        tmp[k] += wheel_G[k, w] * dO
            if dead:
                for k in range(3):
                    tmp[k] = tmp[k] / J[k]
                    omega_new[k] += tmp[k]
                    tmp[k] = tmp[k] * dt
                _turn(BN_new, tmp, w3[7], w3[6])
            _matvec(BN_new, sun_j, tmp)
            gen_new = _panel_power(tmp, panel_normals, panel_gain)
            gen = (0.5 * env_flux[jm] * lit_frac) * (gen_prev + gen_new)
            gen_prev = gen_new
            mech = 0.0
            for w in range(n_w):
                dE = half_Js_over_eff[w] * (Omega_new[w] * Omega_new[w] - Omega[w] * Omega[w])
                mech += max(dE, 0.0)
            mech = mech / dt
            net = gen - loads - mech - mtq_W
            # battery_update
            q0 = charge_J[i]
            if net > 0.0:
                net = min(net, _acceptance(q0, capacity_J, dt, eta_charge, soc_curve, ocv_curve,
                                           resistance_ohm * resistance_c[i], charge_voltage_V,
                                           charge_current_A))
            stored = (net * eta_charge if net > 0.0 else net / eta_discharge) * dt
            q1 = min(max(q0 + stored, 0.0), capacity_J)
            if q1 >= capacity_J and net > 0.0:
                battery_power_W[i] = (q1 - q0) / (dt * eta_charge)
            else:
                battery_power_W[i] = net
            charge_J[i] = q1
            magnetorquer_energy_J[i] += mtq_W * dt
            BNi[:, :] = BN_new
            omega[:] = omega_new
            Omega[:] = Omega_new
            # NativeEngine._check
            if failure[i] == 0:
                code = 0
                if q1 <= 0.0:
                    code = BATTERY_DEPLETED
                t_check = t_s[i] + (j + 1) * dt
                # WheelHold.check: the clocks run for every live copy.
                for w in range(n_w):
                    if abs(Omega[w]) >= wheel_max_speed[w]:
                        if math.isnan(wheel_since_s[i, w]):
                            wheel_since_s[i, w] = t_check
                        if code == 0 and t_check - wheel_since_s[i, w] >= wheel_hold_s:
                            code = WHEEL_SPEED_LIMIT
                    else:
                        wheel_since_s[i, w] = np.nan
                if code:
                    failure[i] = code
                    failure_time_s[i] = t_s[i] + (j + 1) * dt
        # End of the interval.
        last = n_s - 1
        t_s[i] += interval_s
        r_N[i] = env_r[last]
        v_N[i] = env_v[last]
        sun_N[i] = env_sun[last]
        sunlit[i] = env_lit[last]
        _magnetic_field(env_r[last], env_tj[last], B_N[i])
        last_action[i] = a


@_jit
def dcm_to_mrp(C, out):
    """Short-set MRPs of each DCM in ``C`` (n, 3, 3) into ``out`` (n, 3); the same operations
    as ``twin.physics.attitude.dcm_to_mrp``, so the same bits."""
    q = np.empty(4)
    for i in range(C.shape[0]):
        _dcm_to_quaternion(C[i], q)
        den = 1.0 + q[0]
        out[i, 0], out[i, 1], out[i, 2] = q[1] / den, q[2] / den, q[3] / den
