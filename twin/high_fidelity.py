"""The native engine's ``high`` fidelity: the rigid body with reaction wheels under MRP feedback,
integrated with RK4 at ``twin.high_fidelity_step`` (1 s by default), batched over copies.

Equations (Schaub & Junkins ch. 4.5, wheels with spin inertia ``Js`` on axes ``G``):

- ``J d(omega)/dt = -omega x (J omega + G Js Omega) - G u + tau_ext``
- ``d(Omega)/dt = u / Js - G^T d(omega)/dt``
- ``d(sigma)/dt = B(sigma) omega / 4`` (short set kept after each step)

Control (every action but drift), as Basilisk's mrpFeedback with the integral term off:
``L = -K sigma_BR - P omega_BR + omega_RN x (J omega + G Js Omega)`` (the gyroscopic term with the
reference rate only, as mrpFeedback has it: the wheels' momentum deflects a Sun-pointing slew),
mapped to the wheels by the
minimum-norm inverse and clipped to each wheel's torque limit. Sun pointing is two-axis (the
action's panel normal onto the Sun, error about ``n x s``, rates damped to zero), as Basilisk's
sunSafePoint; nadir and inertial hold use the full reference frame. Drift: ``u = 0``.
The magnetorquer command (cross-product law) and the environment are held over each step.
"""

from __future__ import annotations

import numpy as np

from twin.attitude import (
    cross,
    dcm_to_mrp,
    gravity_gradient_torque,
    matvec,
    mrp_rate,
    mrp_shadow,
    mrp_to_dcm,
    slew_axis_angle,
)
from twin.environment import (
    magnetic_field_N,
    solar_flux,
    sun_direction_N,
    sunlit_cylindrical,
)
from twin.power import battery_update, panel_power


def advance_high(engine, action, kind, env, out) -> None:  # noqa: PLR0915 - one integrator loop
    """Advance ``engine``'s copies one decision interval at high fidelity (see module doc)."""
    from twin.native import nadir_dcm

    s, p = engine.state, engine.plant
    n, k = engine.n, engine.k_high
    dt = engine.interval_s / k
    J, Js, G = p.inertia, p.wheel_Js, p.wheel_axes.T  # G: (3, W)
    t_rel = np.arange(k) * dt
    t_orb = (s.start_offset_s + s.t_s)[:, None] + t_rel[None, :]
    r_all, v_all = p.orbit.state(s.M0_rad[:, None], t_orb)
    tj = engine.epoch_j2000_s + t_orb
    sun_all, dist = sun_direction_N(tj)
    lit_all = sunlit_cylindrical(r_all, sun_all)
    flux_all = solar_flux(dist)
    B_all = magnetic_field_N(r_all, tj)
    controlled = (kind != 0)[:, None]
    desat = kind == 2
    pointing = p.action_pointing[action]
    panel_B = p.panel_normals[p.action_panel[action]]
    loads = engine._mode_loads(kind)
    sigma = dcm_to_mrp(s.BN)
    omega, Omega, charge = s.omega_B.copy(), s.wheel_speeds.copy(), s.charge_J.copy()
    u_max = p.wheel_max_torque
    wheel_pinv_axes = np.linalg.pinv(G)  # (W, 3): body torque -> wheel torques

    def control(sig, w, Om, BN, r_N, v_N, sun_N):
        H = J * w + (Om * Js) @ G.T
        sun_B = matvec(BN, sun_N)
        axis, angle = slew_axis_angle(panel_B, sun_B)
        sigma_BR = -axis * np.tan(angle / 4.0)[:, None]
        omega_BR = w
        w_R_B = np.zeros_like(w)
        other = (pointing == 2) | (pointing == 3)
        if other.any():
            RN = np.where((pointing == 2)[:, None, None], nadir_dcm(r_N, v_N), s.hold_BN)
            BR = BN @ np.swapaxes(RN, -1, -2)
            w_RN_N = cross(r_N, v_N) / np.sum(r_N * r_N, axis=-1, keepdims=True)
            w_R_B = np.where((pointing == 2)[:, None], matvec(BN, w_RN_N), 0.0)
            sigma_BR = np.where(other[:, None], dcm_to_mrp(BR), sigma_BR)
            omega_BR = np.where(other[:, None], w - w_R_B, omega_BR)
        L = -p.K * sigma_BR - p.P * omega_BR + cross(w_R_B, H)
        u = np.clip(-(L @ wheel_pinv_axes.T), -u_max, u_max)
        return np.where(controlled, u, 0.0)

    def deriv(sig, w, Om, u, tau_ext):
        H = J * w + (Om * Js) @ G.T
        wdot = (-cross(w, H) - u @ G.T + tau_ext) / J
        Omdot = u / Js - wdot @ G
        return mrp_rate(sig, w), wdot, Omdot

    mtq_energy = np.zeros(n)
    for i in range(k):
        r_N, v_N, sun_N, B_N = r_all[:, i], v_all[:, i], sun_all[:, i], B_all[:, i]
        BN = mrp_to_dcm(sigma)
        B_B = matvec(BN, B_N)
        tau = np.broadcast_to(p.constant_torque, (n, 3)).copy()
        if p.gravity_gradient:
            tau += gravity_gradient_torque(matvec(BN, r_N), J)
        if p.residual_dipole_on:
            tau += cross(np.broadcast_to(p.residual_dipole, (n, 3)), B_B)
        mtq_W = np.zeros(n)
        if desat.any():
            tau_d, mtq_W = engine._dump((Omega * Js) @ G.T, B_B)
            tau += np.where(desat[:, None], tau_d, 0.0)
            mtq_W = np.where(desat, mtq_W, 0.0)
        u = control(sigma, omega, Omega, BN, r_N, v_N, sun_N)
        k1 = deriv(sigma, omega, Omega, u, tau)
        k2 = deriv(*(x + 0.5 * dt * d for x, d in zip((sigma, omega, Omega), k1, strict=True)), u, tau)
        k3 = deriv(*(x + 0.5 * dt * d for x, d in zip((sigma, omega, Omega), k2, strict=True)), u, tau)
        k4 = deriv(*(x + dt * d for x, d in zip((sigma, omega, Omega), k3, strict=True)), u, tau)
        Omega_old = Omega
        sigma, omega, Omega = (
            x + dt / 6.0 * (a + 2 * b + 2 * c + d)
            for x, a, b, c, d in zip((sigma, omega, Omega), k1, k2, k3, k4, strict=True)
        )
        sigma = mrp_shadow(sigma)
        BN_new = mrp_to_dcm(sigma)
        gen = panel_power(matvec(BN_new, sun_N), p.panel_normals, p.panel_gain, 1.0)
        gen = gen * flux_all[:, i] * lit_all[:, i]
        mech = np.sum(np.maximum(u * 0.5 * (Omega + Omega_old), 0.0) / p.wheel_efficiency, axis=-1)
        net = gen - loads - mech - mtq_W
        charge, s.battery_power_W = battery_update(
            charge, net, dt, p.capacity_J, p.eta_charge, p.eta_discharge
        )
        mtq_energy += mtq_W * dt
        s.charge_J, s.omega_B, s.wheel_speeds = charge, omega, Omega
        s.BN = BN_new
        engine._check(out, s.t_s + (i + 1) * dt)
    out.magnetorquer_energy_J += mtq_energy
