"""The native engine's ``high`` fidelity: the rigid body with reaction wheels under MRP feedback,
integrated with RK4 at ``twin.high_fidelity_step`` (1 s by default), batched over copies, with
the flight software laid out as BSK-RL lays out Basilisk's modules.

Equations (Schaub & Junkins ch. 4.5, wheels with spin inertia ``Js`` on axes ``G``):

- ``J d(omega)/dt = -omega x (J omega + G Js Omega) - G u + tau_ext``
- ``d(Omega)/dt = u / Js - G^T d(omega)/dt``
- ``d(sigma)/dt = B(sigma) omega / 4`` (short set kept after each step)

Control (every action but drift), as Basilisk's mrpFeedback with the integral term off:
``L = -K sigma_BR - P omega_BR + omega_RN x (J omega + G Js Omega)``, mapped to the wheels by
the minimum-norm inverse and clipped to each wheel's torque limit.

- Sun pointing is Basilisk's locationPointing as BSK-RL sets it up (the action's panel normal
  ``p`` onto the Sun ``s``, ``useBoresightRateDamping = 1``; :func:`sun_guidance`):
  ``sigma_BR = -tan(phi/4) (p x s)/|p x s|``; the rate error is the backward difference of
  ``sigma_BR`` over one control step, ``omega_BR = 4 B(sigma_BR)^-1 d(sigma_BR)/dt`` (zero on the
  first step after the action starts), plus the body rate about the Sun line ``(omega . s) s``.
  The module leaves ``omega_RN_B`` out of its guidance message, so mrpFeedback sees no reference
  rate and the law is ``L = -K sigma_BR - P omega_BR``. (Damping the whole body rate instead
  slews differently from Basilisk; ``tests/twin/engines/test_high_fidelity.py`` holds this path
  to the BSK-RL charge trace.)
- Nadir and inertial hold use the full reference frame and its rate.
- Order of operations, as in BSK-RL's task priorities: in each 1 s tick the spacecraft integrates
  first, then the reaction-wheel effector reads the command message, then the flight software
  writes a new one. The command computed from the state at ``t`` is therefore applied over
  ``[t + 1, t + 2]``: the wheels apply the previous step's command (kept between intervals),
  and a new action's law first runs one step after the action starts (the step at the start
  belongs to the previous action's software: nothing after reset or drift; the previous
  command held otherwise).
- Drift: no wheel torque (on purpose; Basilisk keeps applying the last command).
- The motor's cut-off, as Basilisk's wheel effector applies it when it reads the command: a
  wheel at its speed limit at the tick's start gets no torque that would spin it faster
  (:func:`twin.engines.wheel_rule.cut_off`); the tick's integration can still carry it past.

The magnetorquer command (cross-product law) and the environment are held over each step.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from twin.engines.base import StepOutcome
from twin.engines.wheel_rule import cut_off
from twin.physics.attitude import (
    cross,
    dcm_to_mrp,
    gravity_gradient_torque,
    matvec,
    mrp_rate,
    mrp_shadow,
    mrp_to_dcm,
    nadir_dcm,
    slew_axis_angle,
)
from twin.physics.environment import (
    magnetic_field_N,
    solar_flux,
    sun_direction_N,
    sunlit_cylindrical,
)
from twin.physics.power import battery_update
from twin.plant import Plant
from twin.state import BatchState
from twin.uncertainty import Perturbation


class Host(Protocol):
    """What the high fidelity reads and calls on the engine it runs in
    (:class:`~twin.engines.native.NativeEngine`, which imports this module, not the reverse)."""

    n: int
    state: BatchState
    plant: Plant
    k_high: int
    interval_s: float
    epoch_j2000_s: float
    perturbation: Perturbation | None
    _J: np.ndarray
    _capacity: float | np.ndarray

    def _panel_gain(self) -> np.ndarray: ...

    def _panel_power(self, sun_B: np.ndarray, gain: np.ndarray) -> np.ndarray: ...

    def _mode_loads(self, kind: np.ndarray) -> np.ndarray: ...

    def _dump(self, hw_B: np.ndarray, B_B: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...

    def _check(self, out: StepOutcome, t_s: np.ndarray) -> None: ...

    def _charge_acceptance(self, charge_J: np.ndarray, dt_s: float) -> np.ndarray: ...


class FlightMemory:
    """What the high fidelity's flight software carries from one step to the next, per copy.

    Attributes:
        u_next: [N*m] Wheel command written at the last step, applied over the next one.
        sigma_BR_old: The Sun-pointing error at the last step (locationPointing's memory).
        has_old: Whether ``sigma_BR_old`` is there (False after the guidance is reset).
        t_s: [s] Simulated time the memory was left at, per copy (NaN: never written).
        action: The action it was left under.
    """

    def __init__(self, n: int, n_wheels: int):
        self.u_next = np.zeros((n, n_wheels))
        self.sigma_BR_old = np.zeros((n, 3))
        self.has_old = np.zeros(n, dtype=bool)
        self.t_s = np.full(n, np.nan)
        self.action = np.full(n, -1, dtype=np.int64)

    def forget_stale(self, t_s: np.ndarray, action: np.ndarray) -> None:
        """Clear the copies whose state is not where this memory left it (a reset, a
        ``set_state``): no command in flight, no previous guidance error."""
        stale = ~((self.t_s == t_s) & (self.action == action))
        self.u_next[stale] = 0.0
        self.has_old[stale] = False


def flight_memory(engine: Host) -> FlightMemory:
    """The engine's :class:`FlightMemory` (made on first use)."""
    mem = getattr(engine, "_flight_memory", None)
    if mem is None or mem.u_next.shape != (engine.n, engine.plant.n_wheels):
        mem = engine._flight_memory = FlightMemory(engine.n, engine.plant.n_wheels)
    return mem


def binv_mrp(sigma: np.ndarray) -> np.ndarray:
    """``B(sigma)^-1 = B(sigma)^T / (1 + |sigma|^2)^2`` (S&J eq. 3.155), shape (..., 3, 3)."""
    s2 = np.sum(sigma * sigma, axis=-1)[..., None, None]
    x, y, z = sigma[..., 0], sigma[..., 1], sigma[..., 2]
    zero = np.zeros_like(x)
    skew_T = -np.stack(
        (np.stack((zero, -z, y), -1), np.stack((z, zero, -x), -1), np.stack((-y, x, zero), -1)), -2
    )
    B_T = (1.0 - s2) * np.eye(3) + 2.0 * skew_T + 2.0 * sigma[..., :, None] * sigma[..., None, :]
    return B_T / (1.0 + s2) ** 2


def sun_guidance(
    panel_B: np.ndarray, sun_B: np.ndarray, omega_B: np.ndarray, sigma_BR_old: np.ndarray,
    has_old: np.ndarray, dt: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Basilisk's locationPointing with boresight rate damping (see the module docstring).

    Returns ``(sigma_BR, omega_BR_B)``; the caller keeps ``sigma_BR`` as the next step's
    ``sigma_BR_old``.
    """
    axis, angle = slew_axis_angle(panel_B, sun_B)
    sigma_BR = -axis * np.tan(angle / 4.0)[..., None]
    rate = 4.0 * matvec(binv_mrp(sigma_BR), (sigma_BR - sigma_BR_old) / dt)
    omega_BR = np.where(has_old[..., None], rate, 0.0)
    omega_BR = omega_BR + np.sum(omega_B * sun_B, axis=-1, keepdims=True) * sun_B
    return sigma_BR, omega_BR


def mrp_feedback(
    K: float, P: float, J: np.ndarray, sigma_BR: np.ndarray, omega_BR: np.ndarray,
    omega_BN: np.ndarray,
) -> np.ndarray:
    """[N*m] Body torque of Basilisk's mrpFeedback as BSK-RL links it (integral off, no wheel
    data, ``d(omega_RN)/dt = 0``), with ``omega_RN = omega_BN - omega_BR``:
    ``L = -K sigma_BR - P omega_BR + omega_RN x (J omega) - J (omega x omega_RN)``."""
    omega_RN = omega_BN - omega_BR
    return (-K * sigma_BR - P * omega_BR + cross(omega_RN, J * omega_BN)
            + J * cross(omega_RN, omega_BN))


def advance_high(  # noqa: PLR0915 - one integrator loop
    engine: Host, action: np.ndarray, kind: np.ndarray, out: StepOutcome
) -> None:
    """Advance ``engine``'s copies one decision interval at high fidelity (see module doc):
    ``action`` and its ``kind`` code per copy; the failures go into ``out``."""
    s, p = engine.state, engine.plant
    n, k = engine.n, engine.k_high
    dt = engine.interval_s / k
    J, Js, G = engine._J, p.wheel_Js, p.wheel_axes.T  # G: (3, W); J per copy when drawn
    pert = engine.perturbation
    torque = p.constant_torque if pert is None else pert.constant_torque
    dipole = p.residual_dipole if pert is None else pert.residual_dipole
    gain = engine._panel_gain()
    # a stopped wheel takes no torque and keeps its speed (zero)
    live = None if pert is None or not (pert.wheel_live < 1.0).any() else pert.wheel_live
    t_rel = np.arange(k) * dt
    t_orb = (s.start_offset_s + s.t_s)[:, None] + t_rel[None, :]
    r_all, v_all = p.orbit.state(s.M0_rad[:, None], t_orb)
    tj = engine.epoch_j2000_s + t_orb
    sun_all, dist = sun_direction_N(tj)
    lit_all = sunlit_cylindrical(r_all, sun_all)
    flux_all = solar_flux(dist)
    B_all = magnetic_field_N(r_all, tj)
    controlled = kind != 0
    desat = kind == 2
    pointing = p.action_pointing[action]
    panel_B = p.panel_normals[p.action_panel[action]]
    loads = engine._mode_loads(kind)
    sigma = dcm_to_mrp(s.BN)
    omega, Omega, charge = s.omega_B.copy(), s.wheel_speeds.copy(), s.charge_J.copy()
    u_max = p.wheel_max_torque
    wheel_pinv_axes = np.linalg.pinv(G)  # (W, 3): body torque -> wheel torques
    # The flight software's memory: nothing in flight after a reset; a new action's guidance
    # starts afresh; the step at an action's start still runs the previous action's software.
    mem = flight_memory(engine)
    prev = s.action
    mem.forget_stale(s.t_s, prev)
    started = action != prev
    mem.has_old[started | ~controlled] = False
    prev_controlled = (prev >= 0) & (p.action_kind[np.maximum(prev, 0)] != 0)
    carried = np.where((prev_controlled & controlled)[:, None], mem.u_next, 0.0)
    other = (pointing == 2) | (pointing == 3)  # nadir, inertial hold; else Sun pointing

    def control(w, BN, r_N, v_N, sun_N, run):
        sun_B = matvec(BN, sun_N)
        sigma_BR, omega_BR = sun_guidance(panel_B, sun_B, w, mem.sigma_BR_old, mem.has_old, dt)
        mem.sigma_BR_old = np.where((run & ~other)[:, None], sigma_BR, mem.sigma_BR_old)
        mem.has_old = np.where(run & ~other, True, mem.has_old)
        if other.any():
            RN = np.where((pointing == 2)[:, None, None], nadir_dcm(r_N, v_N), s.hold_BN)
            BR = BN @ np.swapaxes(RN, -1, -2)
            w_RN_N = cross(r_N, v_N) / np.sum(r_N * r_N, axis=-1, keepdims=True)
            w_R_B = np.where((pointing == 2)[:, None], matvec(BN, w_RN_N), 0.0)
            sigma_BR = np.where(other[:, None], dcm_to_mrp(BR), sigma_BR)
            omega_BR = np.where(other[:, None], w - w_R_B, omega_BR)
        L = mrp_feedback(p.K, p.P, J, sigma_BR, omega_BR, w)
        u = np.clip(-(L @ wheel_pinv_axes.T), -u_max, u_max)
        return np.where(run[:, None], u, 0.0)

    def deriv(sig, w, Om, u, tau_ext):
        H = J * w + (Om * Js) @ G.T
        wdot = (-cross(w, H) - u @ G.T + tau_ext) / J
        Omdot = u / Js - wdot @ G
        if live is not None:
            Omdot = Omdot * live
        return mrp_rate(sig, w), wdot, Omdot

    mtq_energy = np.zeros(n)
    for i in range(k):
        r_N, v_N, sun_N, B_N = r_all[:, i], v_all[:, i], sun_all[:, i], B_all[:, i]
        BN = mrp_to_dcm(sigma)
        B_B = matvec(BN, B_N)
        tau = np.broadcast_to(torque, (n, 3)).copy()
        if p.gravity_gradient:
            tau += gravity_gradient_torque(matvec(BN, r_N), J)
        if p.residual_dipole_on:
            tau += cross(np.broadcast_to(dipole, (n, 3)), B_B)
        mtq_W = np.zeros(n)
        if desat.any():
            tau_d, mtq_W = engine._dump((Omega * Js) @ G.T, B_B)
            tau += np.where(desat[:, None], tau_d, 0.0)
            mtq_W = np.where(desat, mtq_W, 0.0)
        # The wheels apply the command written one step ago; the software writes the next one.
        u = cut_off(np.where(controlled[:, None], mem.u_next, 0.0), Omega, p.wheel_max_speed)
        if live is not None:
            u = u * live
        run = controlled & ~started if i == 0 else controlled
        u_new = control(omega, BN, r_N, v_N, sun_N, run)
        mem.u_next = np.where((started & controlled)[:, None], carried, u_new) if i == 0 else u_new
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
        gen = engine._panel_power(matvec(BN_new, sun_N), gain)
        gen = gen * flux_all[:, i] * lit_all[:, i]
        mech = np.sum(np.maximum(u * 0.5 * (Omega + Omega_old), 0.0) / p.wheel_efficiency, axis=-1)
        net = np.minimum(gen - loads - mech - mtq_W, engine._charge_acceptance(charge, dt))
        charge, s.battery_power_W = battery_update(
            charge, net, dt, engine._capacity, p.eta_charge, p.eta_discharge
        )
        mtq_energy += mtq_W * dt
        s.charge_J, s.omega_B, s.wheel_speeds = charge, omega, Omega
        s.BN = BN_new
        engine._check(out, s.t_s + (i + 1) * dt)
    out.magnetorquer_energy_J += mtq_energy
    mem.t_s = s.t_s + engine.interval_s
    mem.action = np.array(action, dtype=np.int64)
