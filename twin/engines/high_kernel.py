"""The high fidelity's decision interval compiled with numba: one copy at a time, scalar math.

The equations, the flight software's memory and the order of operations are those of the numpy
path in :mod:`twin.engines.high_fidelity` (with the environment sampling and end-of-interval
bookkeeping of ``NativeEngine.advance``), which stays the reference and the fallback when numba
is not installed. The two agree to rounding (numpy evaluates ``tan``, ``arctan2`` and small
matrix products with its SIMD loops and BLAS, this kernel with the C library and plain loops);
``tests/twin/engines/test_high_kernel.py`` pins the agreement over an interval and a rollout.

The environment comes from the fast kernel's scalar models (:mod:`twin.engines.fast_kernel`:
orbit, Sun, shadow, field), so both fidelities see the same orbit. Compiled on first use and
cached next to this file (``cache=True``).
"""

from __future__ import annotations

import math

import numpy as np

from schemas.orbit import MU_EARTH, R_EARTH
from twin.engines.fast_kernel import (
    _acceptance,
    _dcm_to_quaternion,
    _jit,
    _magnetic_field,
    _orbit_state,
    _sun,
    available,
)
from twin.physics.environment import AU_M, SOLAR_FLUX_1AU
from twin.state import ALTITUDE_LOW, BATTERY_DEPLETED, WHEEL_SPEED_LIMIT


@_jit
def _mrp_to_dcm(s, C):
    """``[BN]`` from MRPs (``twin.physics.attitude.mrp_to_dcm``)."""
    s1, s2, s3 = s[0], s[1], s[2]
    q = s1 * s1 + s2 * s2 + s3 * s3
    d = 1.0 / ((1.0 + q) * (1.0 + q))
    a = 1.0 - q
    C[0, 0] = 1.0 + (8.0 * (-(s2 * s2) - s3 * s3)) * d
    C[1, 1] = 1.0 + (8.0 * (-(s1 * s1) - s3 * s3)) * d
    C[2, 2] = 1.0 + (8.0 * (-(s1 * s1) - s2 * s2)) * d
    C[0, 1] = (8.0 * s1 * s2 + 4.0 * a * s3) * d
    C[1, 0] = (8.0 * s1 * s2 - 4.0 * a * s3) * d
    C[0, 2] = (8.0 * s1 * s3 - 4.0 * a * s2) * d
    C[2, 0] = (8.0 * s1 * s3 + 4.0 * a * s2) * d
    C[1, 2] = (8.0 * s2 * s3 + 4.0 * a * s1) * d
    C[2, 1] = (8.0 * s2 * s3 - 4.0 * a * s1) * d


@_jit
def _dcm_to_mrp(C, q, out):
    _dcm_to_quaternion(C, q)
    den = 1.0 + q[0]
    out[0], out[1], out[2] = q[1] / den, q[2] / den, q[3] / den


@_jit
def _deriv(sig, w, Om, u, tau, J, axes, Js, dsig, dw, dOm):
    """RK4 right-hand side (``advance_high``'s ``deriv``)."""
    n_w = len(Om)
    H0, H1, H2 = J[0] * w[0], J[1] * w[1], J[2] * w[2]
    gu0 = gu1 = gu2 = 0.0
    for k in range(n_w):
        h = Om[k] * Js[k]
        H0 += h * axes[k, 0]
        H1 += h * axes[k, 1]
        H2 += h * axes[k, 2]
        gu0 += u[k] * axes[k, 0]
        gu1 += u[k] * axes[k, 1]
        gu2 += u[k] * axes[k, 2]
    wd0 = (-(w[1] * H2 - w[2] * H1) - gu0 + tau[0]) / J[0]
    wd1 = (-(w[2] * H0 - w[0] * H2) - gu1 + tau[1]) / J[1]
    wd2 = (-(w[0] * H1 - w[1] * H0) - gu2 + tau[2]) / J[2]
    dw[0], dw[1], dw[2] = wd0, wd1, wd2
    for k in range(n_w):
        dOm[k] = u[k] / Js[k] - (wd0 * axes[k, 0] + wd1 * axes[k, 1] + wd2 * axes[k, 2])
    s2 = sig[0] * sig[0] + sig[1] * sig[1] + sig[2] * sig[2]
    sw = sig[0] * w[0] + sig[1] * w[1] + sig[2] * w[2]
    a = 1.0 - s2
    dsig[0] = 0.25 * (a * w[0] + 2.0 * (sig[1] * w[2] - sig[2] * w[1]) + 2.0 * sig[0] * sw)
    dsig[1] = 0.25 * (a * w[1] + 2.0 * (sig[2] * w[0] - sig[0] * w[2]) + 2.0 * sig[1] * sw)
    dsig[2] = 0.25 * (a * w[2] + 2.0 * (sig[0] * w[1] - sig[1] * w[0]) + 2.0 * sig[2] * sw)


@_jit
def _control(w, BN, r_N, v_N, sun_N, hold, pointing, panel, sig_old, has_old, dt, K, P, J,
             pinv_axes, u_max, u_out, v3, m3):
    """The flight software for one tick (``advance_high``'s ``control``, ``run`` true): wheel
    torques into ``u_out``; returns the new Sun-guidance error's norm flag (1.0 if it wrote
    ``sig_old``, else 0.0). Scratch: ``v3`` (6, 3), ``m3`` (3, 3, 3)."""
    sigma_BR = v3[0]
    omega_BR = v3[1]
    wrote = 0.0
    if pointing != 2 and pointing != 3:
        sb0 = BN[0, 0] * sun_N[0] + BN[0, 1] * sun_N[1] + BN[0, 2] * sun_N[2]
        sb1 = BN[1, 0] * sun_N[0] + BN[1, 1] * sun_N[1] + BN[1, 2] * sun_N[2]
        sb2 = BN[2, 0] * sun_N[0] + BN[2, 1] * sun_N[1] + BN[2, 2] * sun_N[2]
        # slew_axis_angle(panel, sun_B)
        a0 = panel[1] * sb2 - panel[2] * sb1
        a1 = panel[2] * sb0 - panel[0] * sb2
        a2 = panel[0] * sb1 - panel[1] * sb0
        s = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
        c = panel[0] * sb0 + panel[1] * sb1 + panel[2] * sb2
        angle = math.atan2(s, c)
        if s < 1e-12:
            if abs(panel[0]) < 0.9:
                f0, f1, f2 = 1.0, 0.0, 0.0
            else:
                f0, f1, f2 = 0.0, 1.0, 0.0
            a0 = panel[1] * f2 - panel[2] * f1
            a1 = panel[2] * f0 - panel[0] * f2
            a2 = panel[0] * f1 - panel[1] * f0
        na = math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
        t4 = math.tan(angle / 4.0)
        x, y, z = -(a0 / na) * t4, -(a1 / na) * t4, -(a2 / na) * t4
        sigma_BR[0], sigma_BR[1], sigma_BR[2] = x, y, z
        r0 = r1 = r2 = 0.0
        if has_old:
            # 4 B(sigma)^-1 d(sigma)/dt, B^-1 = B^T / (1 + s2)^2
            s2 = x * x + y * y + z * z
            d0 = (x - sig_old[0]) / dt
            d1 = (y - sig_old[1]) / dt
            d2 = (z - sig_old[2]) / dt
            g = 4.0 / ((1.0 + s2) * (1.0 + s2))
            b = 1.0 - s2
            sd = x * d0 + y * d1 + z * d2
            # B^T d = (1 - s2) d - 2 sigma x d + 2 sigma (sigma . d)
            r0 = g * (b * d0 - 2.0 * (y * d2 - z * d1) + 2.0 * x * sd)
            r1 = g * (b * d1 - 2.0 * (z * d0 - x * d2) + 2.0 * y * sd)
            r2 = g * (b * d2 - 2.0 * (x * d1 - y * d0) + 2.0 * z * sd)
        ws = w[0] * sb0 + w[1] * sb1 + w[2] * sb2
        omega_BR[0], omega_BR[1], omega_BR[2] = r0 + ws * sb0, r1 + ws * sb1, r2 + ws * sb2
        sig_old[0], sig_old[1], sig_old[2] = x, y, z
        wrote = 1.0
    else:
        RN = m3[0]
        if pointing == 2:  # nadir_dcm(r_N, v_N)
            rn = math.sqrt(r_N[0] * r_N[0] + r_N[1] * r_N[1] + r_N[2] * r_N[2])
            z0, z1, z2 = -r_N[0] / rn, -r_N[1] / rn, -r_N[2] / rn
            y0 = z1 * v_N[2] - z2 * v_N[1]
            y1 = z2 * v_N[0] - z0 * v_N[2]
            y2 = z0 * v_N[1] - z1 * v_N[0]
            yn = math.sqrt(y0 * y0 + y1 * y1 + y2 * y2)
            y0, y1, y2 = y0 / yn, y1 / yn, y2 / yn
            RN[0, 0] = y1 * z2 - y2 * z1
            RN[0, 1] = y2 * z0 - y0 * z2
            RN[0, 2] = y0 * z1 - y1 * z0
            RN[1, 0], RN[1, 1], RN[1, 2] = y0, y1, y2
            RN[2, 0], RN[2, 1], RN[2, 2] = z0, z1, z2
        else:
            RN[:, :] = hold
        BR = m3[1]
        for i in range(3):
            for j in range(3):
                BR[i, j] = BN[i, 0] * RN[j, 0] + BN[i, 1] * RN[j, 1] + BN[i, 2] * RN[j, 2]
        _dcm_to_mrp(BR, v3[2], sigma_BR)
        wr0 = wr1 = wr2 = 0.0
        if pointing == 2:
            r2n = r_N[0] * r_N[0] + r_N[1] * r_N[1] + r_N[2] * r_N[2]
            c0 = (r_N[1] * v_N[2] - r_N[2] * v_N[1]) / r2n
            c1 = (r_N[2] * v_N[0] - r_N[0] * v_N[2]) / r2n
            c2 = (r_N[0] * v_N[1] - r_N[1] * v_N[0]) / r2n
            wr0 = BN[0, 0] * c0 + BN[0, 1] * c1 + BN[0, 2] * c2
            wr1 = BN[1, 0] * c0 + BN[1, 1] * c1 + BN[1, 2] * c2
            wr2 = BN[2, 0] * c0 + BN[2, 1] * c1 + BN[2, 2] * c2
        omega_BR[0], omega_BR[1], omega_BR[2] = w[0] - wr0, w[1] - wr1, w[2] - wr2
    # mrp_feedback
    o0, o1, o2 = w[0] - omega_BR[0], w[1] - omega_BR[1], w[2] - omega_BR[2]
    h0, h1, h2 = J[0] * w[0], J[1] * w[1], J[2] * w[2]
    L0 = (-K * sigma_BR[0] - P * omega_BR[0] + (o1 * h2 - o2 * h1)
          + J[0] * (o1 * w[2] - o2 * w[1]))
    L1 = (-K * sigma_BR[1] - P * omega_BR[1] + (o2 * h0 - o0 * h2)
          + J[1] * (o2 * w[0] - o0 * w[2]))
    L2 = (-K * sigma_BR[2] - P * omega_BR[2] + (o0 * h1 - o1 * h0)
          + J[2] * (o0 * w[1] - o1 * w[0]))
    for k in range(len(u_out)):
        uk = -(L0 * pinv_axes[k, 0] + L1 * pinv_axes[k, 1] + L2 * pinv_axes[k, 2])
        u_out[k] = min(max(uk, -u_max[k]), u_max[k])
    return wrote


@_jit
def advance_high(  # noqa: PLR0913, PLR0912, PLR0915 - one flat kernel, arguments as NativeEngine holds them
    action, t_s, start_offset_s, M0_rad, BN, hold_BN, omega_B, wheel_speeds, charge_J,
    battery_power_W, r_N, v_N, sun_N, sunlit, B_N, last_action,
    failure, failure_time_s, magnetorquer_energy_J, wheel_since_s,
    mem_u_next, mem_sigma_old, mem_has_old, mem_t_s, mem_action,
    orbit, offsets, actions, vectors, wheels, panels, rods, fparams, iparams,
    inertia_c, torque_c, dipole_c, gain_c, capacity_c, wheel_live_c, rod_live_c,
    soc_curve, ocv_curve, resistance_ohm, charge_voltage_V, charge_current_A, resistance_c,
):
    """Hold ``action[i]`` on every copy ``i`` for one decision interval at high fidelity, in
    place: the state arrays are a :class:`~twin.state.BatchState`'s, the outcome arrays a
    :class:`~twin.engines.base.StepOutcome`'s, ``wheel_since_s`` the wheel rule's clocks,
    ``mem_*`` a :class:`~twin.engines.high_fidelity.FlightMemory`'s; the rest is the plant,
    packed in a few arrays (fewer arguments to pass per call) as :func:`pack_plant` lays it out,
    and last each copy's drawn spacecraft (``*_c``, as :func:`twin.engines.fast_kernel.advance_fast`
    takes them) in place of the plant's inertia, constant torque, residual dipole, panel gains
    and capacity, and after them the battery's CC-CV charging (as ``advance_fast`` takes it).
    """
    (epoch_j2000_s, min_radius_m, interval_s, wheel_base_W, thruster_power, desat_gain, K, P,
     capacity_J, eta_charge, eta_discharge, load_base, load_adcs, load_payload, load_desat,
     wheel_hold_s) = (fparams[0], fparams[1], fparams[2], fparams[3], fparams[4], fparams[5],
                      fparams[6], fparams[7], fparams[8], fparams[9], fparams[10], fparams[11],
                      fparams[12], fparams[13], fparams[14], fparams[15])
    k_high = iparams[0]
    gravity_gradient, residual_dipole_on, has_rods = iparams[1] != 0, iparams[2] != 0, iparams[3] != 0
    action_kind, action_pointing, action_panel = actions[:, 0], actions[:, 1], actions[:, 2]
    J, constant_torque, residual_dipole, thruster_torque_max = (
        vectors[0], vectors[1], vectors[2], vectors[3])
    wheel_axes = wheels[:, 0:3]
    wheel_pinv_axes = wheels[:, 3:6]
    wheel_Js, wheel_max_torque, wheel_max_speed, wheel_efficiency = (
        wheels[:, 6], wheels[:, 7], wheels[:, 8], wheels[:, 9])
    panel_normals, panel_gain = panels[:, 0:3], panels[:, 3]
    rod_axes, rod_pinv, rod_max, rod_power = rods[:, 0:3], rods[:, 3:6], rods[:, 6], rods[:, 7]
    n = len(t_s)
    n_w = wheel_speeds.shape[1]
    dt = interval_s / k_high
    r = np.empty(3)
    v = np.empty(3)
    sun = np.empty(3)
    Bn = np.empty(3)
    BB = np.empty(3)
    tau = np.empty(3)
    sig = np.empty(3)
    w = np.empty(3)
    Om = np.empty(n_w)
    Om_old = np.empty(n_w)
    u = np.empty(n_w)
    u_new = np.empty(n_w)
    carried = np.empty(n_w)
    ks = np.empty((4, 3))
    kw = np.empty((4, 3))
    kO = np.empty((4, n_w))
    ts = np.empty(3)
    tw = np.empty(3)
    tO = np.empty(n_w)
    q4 = np.empty(4)
    C = np.empty((3, 3))
    v3 = np.empty((6, 3))
    m3 = np.empty((3, 3, 3))
    sig_old = np.empty(3)
    for i in range(n):
        J = inertia_c[i]
        constant_torque = torque_c[i]
        residual_dipole = dipole_c[i]
        panel_gain = gain_c[i]
        capacity_J = capacity_c[i]
        live = wheel_live_c[i]
        a = action[i]
        kind = action_kind[a]
        pointing = action_pointing[a]
        panel = panel_normals[action_panel[a]]
        prev = last_action[i]
        controlled = kind != 0
        desat = kind == 2
        if a != prev:
            hold_BN[i] = BN[i]
        t0 = start_offset_s[i] + t_s[i]
        # The altitude check at the fast fidelity's sample times (NativeEngine.advance).
        for k in range(len(offsets)):
            _orbit_state(orbit, M0_rad[i], t0 + offsets[k], r, v)
            if math.sqrt(r[0] * r[0] + r[1] * r[1] + r[2] * r[2]) < min_radius_m:
                failure[i] = ALTITUDE_LOW
                failure_time_s[i] = t_s[i] + offsets[k]
                break
        loads = (
            load_base + wheel_base_W + (load_adcs if kind != 0 else 0.0)
            + (load_payload if kind == 3 else 0.0) + (load_desat if kind == 2 else 0.0)
        )
        # The flight software's memory (FlightMemory.forget_stale and the action's start).
        if not (mem_t_s[i] == t_s[i] and mem_action[i] == prev):
            mem_u_next[i, :] = 0.0
            mem_has_old[i] = False
        started = a != prev
        if started or not controlled:
            mem_has_old[i] = False
        prev_controlled = prev >= 0 and action_kind[max(prev, 0)] != 0
        for k in range(n_w):
            carried[k] = mem_u_next[i, k] if (prev_controlled and controlled) else 0.0
        has_old = mem_has_old[i]
        sig_old[:] = mem_sigma_old[i]
        _dcm_to_mrp(BN[i], q4, sig)
        w[:] = omega_B[i]
        Om[:] = wheel_speeds[i]
        q = charge_J[i]
        mtq_energy = 0.0
        for step in range(k_high):
            t = t0 + step * dt
            _orbit_state(orbit, M0_rad[i], t, r, v)
            tj = epoch_j2000_s + t
            dist = _sun(tj, sun)
            flux = SOLAR_FLUX_1AU * (AU_M / dist) ** 2
            along = r[0] * sun[0] + r[1] * sun[1] + r[2] * sun[2]
            rr = r[0] * r[0] + r[1] * r[1] + r[2] * r[2]
            lit = 1.0 if (along > 0.0) or (rr - along * along > R_EARTH * R_EARTH) else 0.0
            _magnetic_field(r, tj, Bn)
            _mrp_to_dcm(sig, C)
            for k in range(3):
                BB[k] = C[k, 0] * Bn[0] + C[k, 1] * Bn[1] + C[k, 2] * Bn[2]
                tau[k] = constant_torque[k]
            if gravity_gradient:
                x = C[0, 0] * r[0] + C[0, 1] * r[1] + C[0, 2] * r[2]
                y = C[1, 0] * r[0] + C[1, 1] * r[1] + C[1, 2] * r[2]
                z = C[2, 0] * r[0] + C[2, 1] * r[1] + C[2, 2] * r[2]
                r2 = x * x + y * y + z * z
                rn = math.sqrt(r2)
                x, y, z = x / rn, y / rn, z / rn
                coef = 3.0 * MU_EARTH / (r2 * rn)
                Jx, Jy, Jz = J[0] * x, J[1] * y, J[2] * z
                tau[0] += coef * (y * Jz - z * Jy)
                tau[1] += coef * (z * Jx - x * Jz)
                tau[2] += coef * (x * Jy - y * Jx)
            if residual_dipole_on:
                m0, m1, m2 = residual_dipole[0], residual_dipole[1], residual_dipole[2]
                tau[0] += m1 * BB[2] - m2 * BB[1]
                tau[1] += m2 * BB[0] - m0 * BB[2]
                tau[2] += m0 * BB[1] - m1 * BB[0]
            mtq_W = 0.0
            if desat:  # NativeEngine._dump of the wheels' momentum
                h0 = h1 = h2 = 0.0
                for k in range(n_w):
                    hk = Om[k] * wheel_Js[k]
                    h0 += hk * wheel_axes[k, 0]
                    h1 += hk * wheel_axes[k, 1]
                    h2 += hk * wheel_axes[k, 2]
                if has_rods:
                    bd = max(BB[0] * BB[0] + BB[1] * BB[1] + BB[2] * BB[2], 1e-30)
                    mb0 = desat_gain * (h1 * BB[2] - h2 * BB[1]) / bd
                    mb1 = desat_gain * (h2 * BB[0] - h0 * BB[2]) / bd
                    mb2 = desat_gain * (h0 * BB[1] - h1 * BB[0]) / bd
                    mx = my = mz = 0.0
                    for k in range(len(rod_max)):
                        d = mb0 * rod_pinv[k, 0] + mb1 * rod_pinv[k, 1] + mb2 * rod_pinv[k, 2]
                        d = min(max(d, -rod_max[k]), rod_max[k]) * rod_live_c[i, k]
                        mtq_W += abs(d) / rod_max[k] * rod_power[k]
                        mx += d * rod_axes[k, 0]
                        my += d * rod_axes[k, 1]
                        mz += d * rod_axes[k, 2]
                    tau[0] += my * BB[2] - mz * BB[1]
                    tau[1] += mz * BB[0] - mx * BB[2]
                    tau[2] += mx * BB[1] - my * BB[0]
                else:
                    duty = 0.0
                    hh = (h0, h1, h2)
                    for k in range(3):
                        tk = min(max(-desat_gain * hh[k], -thruster_torque_max[k]),
                                 thruster_torque_max[k])
                        duty = max(duty, abs(tk) / max(thruster_torque_max[k], 1e-30))
                        tau[k] += tk
                    mtq_W = duty * thruster_power
            # The wheels apply the command written one tick ago, after the motor's cut-off;
            # the software writes the next one.
            for k in range(n_w):
                uk = mem_u_next[i, k] if controlled else 0.0
                if abs(Om[k]) >= wheel_max_speed[k] and Om[k] * uk >= 0.0:
                    uk = 0.0
                u[k] = uk * live[k]  # a stopped wheel takes no torque
            run = controlled and not started if step == 0 else controlled
            if run:
                if _control(w, C, r, v, sun, hold_BN[i], pointing, panel, sig_old, has_old,
                            dt, K, P, J, wheel_pinv_axes, wheel_max_torque, u_new, v3,
                            m3) > 0.0:
                    has_old = True
            else:
                u_new[:] = 0.0
            if step == 0 and started and controlled:
                mem_u_next[i, :] = carried
            else:
                mem_u_next[i, :] = u_new
            # RK4
            _deriv(sig, w, Om, u, tau, J, wheel_axes, wheel_Js, ks[0], kw[0], kO[0])
            for k in range(n_w):
                kO[0, k] *= live[k]  # and keeps its speed
            for st in range(1, 4):
                h = 0.5 * dt if st < 3 else dt
                for k in range(3):
                    ts[k] = sig[k] + h * ks[st - 1, k]
                    tw[k] = w[k] + h * kw[st - 1, k]
                for k in range(n_w):
                    tO[k] = Om[k] + h * kO[st - 1, k]
                _deriv(ts, tw, tO, u, tau, J, wheel_axes, wheel_Js, ks[st], kw[st], kO[st])
                for k in range(n_w):
                    kO[st, k] *= live[k]
            Om_old[:] = Om
            for k in range(3):
                sig[k] = sig[k] + dt / 6.0 * (ks[0, k] + 2 * ks[1, k] + 2 * ks[2, k] + ks[3, k])
                w[k] = w[k] + dt / 6.0 * (kw[0, k] + 2 * kw[1, k] + 2 * kw[2, k] + kw[3, k])
            for k in range(n_w):
                Om[k] = Om[k] + dt / 6.0 * (kO[0, k] + 2 * kO[1, k] + 2 * kO[2, k] + kO[3, k])
            s2 = sig[0] * sig[0] + sig[1] * sig[1] + sig[2] * sig[2]
            if s2 > 1.0:  # mrp_shadow
                for k in range(3):
                    sig[k] = -sig[k] / s2
            _mrp_to_dcm(sig, C)
            gen = 0.0
            sb0 = C[0, 0] * sun[0] + C[0, 1] * sun[1] + C[0, 2] * sun[2]
            sb1 = C[1, 0] * sun[0] + C[1, 1] * sun[1] + C[1, 2] * sun[2]
            sb2 = C[2, 0] * sun[0] + C[2, 1] * sun[1] + C[2, 2] * sun[2]
            for p in range(len(panel_gain)):
                cs = sb0 * panel_normals[p, 0] + sb1 * panel_normals[p, 1] + sb2 * panel_normals[p, 2]
                gen += max(cs, 0.0) * panel_gain[p]
            gen = gen * flux * lit
            mech = 0.0
            for k in range(n_w):
                mech += max(u[k] * 0.5 * (Om[k] + Om_old[k]), 0.0) / wheel_efficiency[k]
            net = gen - loads - mech - mtq_W
            # battery_update
            if net > 0.0:
                net = min(net, _acceptance(q, capacity_J, dt, eta_charge, soc_curve, ocv_curve,
                                           resistance_ohm * resistance_c[i], charge_voltage_V,
                                           charge_current_A))
            stored = (net * eta_charge if net > 0.0 else net / eta_discharge) * dt
            q1 = min(max(q + stored, 0.0), capacity_J)
            if q1 >= capacity_J and net > 0.0:
                battery_power_W[i] = (q1 - q) / (dt * eta_charge)
            else:
                battery_power_W[i] = net
            q = q1
            mtq_energy += mtq_W * dt
            # NativeEngine._check
            if failure[i] == 0:
                t_check = t_s[i] + (step + 1) * dt
                code = BATTERY_DEPLETED if q <= 0.0 else 0
                for k in range(n_w):
                    if abs(Om[k]) >= wheel_max_speed[k]:
                        if math.isnan(wheel_since_s[i, k]):
                            wheel_since_s[i, k] = t_check
                        if code == 0 and t_check - wheel_since_s[i, k] >= wheel_hold_s:
                            code = WHEEL_SPEED_LIMIT
                    else:
                        wheel_since_s[i, k] = np.nan
                if code:
                    failure[i] = code
                    failure_time_s[i] = t_check
        BN[i] = C
        omega_B[i] = w
        wheel_speeds[i] = Om
        charge_J[i] = q
        mem_has_old[i] = has_old
        mem_sigma_old[i] = sig_old
        magnetorquer_energy_J[i] += mtq_energy
        mem_t_s[i] = t_s[i] + interval_s
        mem_action[i] = a
        # End of the interval.
        t_end = t0 + interval_s
        _orbit_state(orbit, M0_rad[i], t_end, r, v)
        r_N[i] = r
        v_N[i] = v
        tj = epoch_j2000_s + t_end
        _sun(tj, sun)
        sun_N[i] = sun
        along = r[0] * sun[0] + r[1] * sun[1] + r[2] * sun[2]
        rr = r[0] * r[0] + r[1] * r[1] + r[2] * r[2]
        sunlit[i] = 1.0 if (along > 0.0) or (rr - along * along > R_EARTH * R_EARTH) else 0.0
        _magnetic_field(r, tj, B_N[i])
        t_s[i] += interval_s
        last_action[i] = a


def pack_plant(engine) -> tuple:
    """A :class:`~twin.engines.native.NativeEngine`'s plant and settings as the trailing
    arguments of :func:`advance_high`: ``orbit`` (the fast kernel's), ``offsets`` (the altitude
    check's sample times), then per action (kind, pointing, panel), the vectors (inertia,
    constant torque, residual dipole, thruster torque limits), per wheel (axis, minimum-norm
    row from body torque, Js, torque limit, speed limit, efficiency), per panel (normal, gain),
    per rod (axis, minimum-norm row, limit, power), the float and the integer settings."""
    p = engine.plant

    def arr(x, dtype=np.float64):
        return np.ascontiguousarray(x, dtype=dtype)

    actions = arr(np.stack((p.action_kind, p.action_pointing, p.action_panel), axis=1), np.int64)
    vectors = arr(np.stack((p.inertia, p.constant_torque, p.residual_dipole,
                            p.thruster_torque_max)))
    pinv = np.linalg.pinv(p.wheel_axes.T)  # (W, 3): body torque -> wheel torques
    wheels = arr(np.column_stack((p.wheel_axes, pinv, p.wheel_Js, p.wheel_max_torque,
                                  p.wheel_max_speed, p.wheel_efficiency)))
    panels = arr(np.column_stack((p.panel_normals, p.panel_gain)))
    rods = arr(np.column_stack((p.rod_axes.reshape(-1, 3), p.rod_pinv.reshape(-1, 3),
                                p.rod_max, p.rod_power)).reshape(-1, 8))
    fparams = arr([engine.epoch_j2000_s, p.min_radius_m, engine.interval_s,
                   float(np.sum(p.wheel_base_power)), p.thruster_power, p.desat_gain, p.K, p.P,
                   p.capacity_J, p.eta_charge, p.eta_discharge, p.load_base, p.load_adcs,
                   p.load_payload, p.load_desat, engine.wheel_hold.hold_s])
    iparams = arr([engine.k_high, bool(p.gravity_gradient), bool(p.residual_dipole_on),
                   len(p.rod_max) > 0], np.int64)
    return (engine._kernel_arguments()[0], arr(engine._offsets), actions, vectors, wheels,
            panels, rods, fparams, iparams)


__all__ = ["advance_high", "available", "pack_plant"]
