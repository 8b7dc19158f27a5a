"""The native numpy engine: every copy stepped in array operations.

Two fidelities (``mission.twin.fidelity``):

``fast`` (default, reduced order). Each decision interval is cut into substeps of
``twin.integrator_step`` (60 s by default); the orbit, Sun and shadow are evaluated analytically
at ``twin.eclipse_step`` samples in one array call, so eclipse entry and exit are resolved to
that step (the orbit's short-period terms exactly at the interval's ends, interpolated between:
``OrbitModel.interval_states``).

- Controlled actions (charge, desaturate, payload) *slew at rate then hold*: each substep the
  body turns about the eigenaxis toward the reference (the action's panel normal at the Sun,
  +z at nadir with +x along track, or the attitude held when the action began) as the MRP
  loop ``K``, ``P`` would with its inertia neglected (``sin(phi/4)`` decays as
  ``exp(-K t / 4P)``), at most ``slew_rate * dt``, and then follows it. The wheels take up
  whatever the body does not carry: the total momentum ``H_N`` integrates the external
  torques (constant, gravity gradient, residual dipole, magnetorquers), and
  ``h_wheels_B = [BN] H_N - I omega_ref``, distributed over the wheels by the minimum-norm map
  (null-space speeds are kept).
- Drift: the flight software is off, so no wheel torque at all (Basilisk keeps its last
  command; we do not). The body and the wheels form a free gyrostat, integrated in splits with
  the total momentum frozen over each: the Euler equation is then linear and solved exactly
  (the fast nutation the wheel momentum causes needs no small step, and the kinetic energy is
  kept), and the attitude turns by the closed-form integral of the rate. External torques enter
  as kicks. Each wheel keeps its absolute spin, so its speed relative to the body moves by
  ``-g . d(omega)``.

With numba installed the fast fidelity runs compiled (:mod:`twin.engines.fast_kernel`: the same
equations one copy at a time, agreeing with the numpy path here to rounding);
``NativeEngine.use_kernel = False`` runs this numpy path, the reference.

``high`` integrates the full rigid body with reaction wheels (RK4 at ``twin.high_fidelity_step``,
1 s by default) under Basilisk's flight software as BSK-RL wires it (:mod:`twin.engines.high_fidelity`):
locationPointing for Sun pointing, mrpFeedback with the integral term off and no wheel data,
the wheel torques clipped to their limits and applied one step after the state they came from;
the same magnetorquer law, power and battery.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from schemas.mission import MissionConfig
from twin.engines.base import StepOutcome
from twin.engines.wheel_rule import WheelHold
from twin.physics.attitude import (
    cross,
    dcm_error_axis_angle,
    dcm_to_quaternion,
    frame_rotation,
    gravity_gradient_torque,
    matTvec,
    matvec,
    mrp_to_dcm,
    nadir_dcm,
    quaternion_compose,
    quaternion_to_dcm,
    random_dcm,
    slew_axis_angle,
)
from twin.physics.battery import charge_acceptance_W
from twin.physics.environment import (
    magnetic_field_N,
    seconds_since_j2000,
    solar_flux,
    sun_direction_N,
    sunlit_cylindrical,
)
from twin.physics.momentum import (
    magnetorquer_dipoles,
    magnetorquer_power,
    magnetorquer_torque,
    thruster_torque,
)
from twin.physics.power import battery_update, panel_power
from twin.physics.wheels import has_null_space
from twin.plant import Plant
from twin.starts import WheelStarts
from twin.state import (
    ALTITUDE_LOW,
    BATTERY_DEPLETED,
    WHEEL_SPEED_LIMIT,
    BatchState,
    SatState,
)
from twin.uncertainty import Perturbation


def _kernel_available() -> bool:
    from twin.engines.fast_kernel import available

    return available()


#: [rad] Largest body rotation per drift split step.
DRIFT_MAX_ANGLE = 0.5
#: Most split steps per drift substep.
DRIFT_MAX_SPLITS = 4


class NativeEngine:
    """The native engine (see the module docstring). Implements :class:`twin.engines.base.Engine`."""

    def __init__(self, mission: MissionConfig, n: int, duration_s: float):
        self.mission = mission
        self.plant = Plant.from_mission(mission)
        self.n = n
        self.duration_s = float(duration_s)
        self.interval_s = float(mission.episode.decision_interval)
        settings = mission.twin
        self.fidelity = settings.fidelity
        self.k_sub = max(1, math.ceil(self.interval_s / settings.integrator_step - 1e-9))
        self.dt_sub = self.interval_s / self.k_sub
        self.m_samples = max(1, math.ceil(self.dt_sub / settings.eclipse_step - 1e-9))
        self.k_high = max(1, math.ceil(self.interval_s / settings.high_fidelity_step - 1e-9))
        self.epoch_j2000_s = seconds_since_j2000(mission.orbit.epoch_utc)
        spare = float(mission.episode.duration) - self.duration_s
        self.max_start_offset_s = max(0.0, spare) if settings.random_start else 0.0
        self.state = BatchState.zeros(n, self.plant.n_wheels)
        p = self.plant
        self._G = p.wheel_matrix  # (3, W)
        #: More wheels than axes: a reset's draw is put at its minimum-norm split.
        self._wheel_null = has_null_space(self._G)
        self._wheel_base_W = float(np.sum(p.wheel_base_power))
        self._half_Js_over_eff = 0.5 * p.wheel_Js / p.wheel_efficiency
        self._has_rods = len(p.rod_max) > 0
        self._has_thrusters = bool(np.any(p.thruster_torque_max > 0))
        K = self.k_sub * self.m_samples
        self._offsets = np.append((np.arange(K) + 0.5) * (self.interval_s / K), self.interval_s)
        self._mid = np.arange(self.k_sub) * self.m_samples + self.m_samples // 2
        # The interval's exact orbit nodes, each sample's segment between two and where in it.
        self._orbit_nodes = p.orbit.interval_nodes(self.interval_s)
        seg = np.searchsorted(self._orbit_nodes, self._offsets, side="right") - 1
        self._sample_segment = np.clip(seg, 0, len(self._orbit_nodes) - 2)
        self._sample_x = (self._offsets - self._orbit_nodes[self._sample_segment]) / np.diff(
            self._orbit_nodes)[self._sample_segment]
        self._mrp_decay = math.exp(-p.K * self.dt_sub / (4.0 * p.P))
        #: The wheel-speed failure rule's clocks (twin.engines.wheel_rule).
        self.wheel_hold = WheelHold(n, p.n_wheels, mission.episode.failure.wheel_speed_limit.hold)
        #: Each copy's drawn spacecraft (twin.uncertainty); None: the plant's, for every copy.
        self.perturbation = Perturbation.of(mission, p, n)
        pert = self.perturbation
        self._J = p.inertia if pert is None else pert.inertia
        self._capacity = p.capacity_J if pert is None else pert.capacity_J
        self._per_copy = self._per_copy_arguments()
        #: The battery's CC-CV charging (twin.physics.battery) as the kernels' last arguments:
        #: curve, declared resistance, limits, and each copy's resistance scale (drawn in place).
        b = mission.battery
        self._battery = (
            np.ascontiguousarray(b.soc_curve, dtype=np.float64),
            np.ascontiguousarray(b.ocv_curve, dtype=np.float64), np.float64(b.internal_resistance),
            np.float64(b.charge_voltage_V), np.float64(b.charge_current_A),
            pert.resistance_scale if pert is not None else np.ones(n))
        #: Run the compiled kernel (twin.engines.fast_kernel, or twin.engines.high_kernel at
        #: high fidelity) when numba is installed; False runs the numpy path, the reference.
        self.use_kernel = _kernel_available()
        self._kernel_plant = (
            self._kernel_arguments() if self.fidelity == "fast" else self._high_kernel_arguments()
        ) if self.use_kernel else ()

    # ----------------------------------------------------------------------------------- reset
    def reset(self, index: np.ndarray, rngs: Sequence[np.random.Generator]) -> None:
        """Fresh initial conditions for the copies in ``index`` (see :mod:`twin.engines.base`)."""
        s, p, m = self.state, self.plant, self.mission
        init, battery = m.episode.initial, m.battery
        # each wheel on its own, or all at one saturation (twin.starts)
        wheels = WheelStarts(init, p.wheel_max_speed, self._G, p.wheel_pinv, self._wheel_null)
        for j, i in enumerate(np.asarray(index, dtype=int)):
            rng = rngs[j]
            s.wheel_speeds[i] = wheels.draw(rng)
            s.omega_B[i] = rng.uniform(-init.max_body_rate, init.max_body_rate, 3)
            s.BN[i] = random_dcm(rng) if init.random_attitude else np.eye(3)
            # The file's phase, or a random point of the same mean orbit.
            s.M0_rad[i] = (p.orbit.mean_anomaly_of(rng.uniform(0.0, 2 * np.pi))
                           if init.random_orbit_phase else p.orbit.M0_rad)
            s.charge_J[i] = rng.uniform(battery.initial_charge.low, battery.initial_charge.high) * (
                p.capacity_J
            )
            s.start_offset_s[i] = rng.uniform(0.0, self.max_start_offset_s)
        index = np.asarray(index, dtype=int)
        s.t_s[index] = 0.0
        s.action[index] = -1
        s.battery_power_W[index] = 0.0
        s.hold_BN[index] = s.BN[index]
        self.wheel_hold.clear(index)
        if self.perturbation is not None:
            self.perturbation.draw(index, rngs)
            # the same drawn fraction of the drawn capacity
            s.charge_J[index] *= self.perturbation.capacity_J[index] / p.capacity_J
        self._refresh_environment(index)

    def set_state(self, i: int, state: SatState) -> None:
        """Overwrite copy ``i`` with ``state`` (orbit phase is taken from its position)."""
        s, p = self.state, self.plant
        s.t_s[i] = state.sim_time_s
        s.BN[i] = mrp_to_dcm(np.asarray(state.sigma_BN, dtype=float))
        s.hold_BN[i] = s.BN[i]
        s.omega_B[i] = state.omega_BN_B
        s.wheel_speeds[i] = state.wheel_speeds
        s.charge_J[i] = state.battery_charge_J
        s.battery_power_W[i] = state.battery_power_W
        s.action[i] = state.action
        offset = (state.epoch - self.mission.orbit.epoch_utc).total_seconds()
        s.start_offset_s[i] = offset
        # Orbit phase: the mean anomaly that puts the copy where ``state`` says it is.
        s.M0_rad[i] = p.orbit.phase_of(np.asarray(state.r_BN_N, dtype=float),
                                       offset + state.sim_time_s)
        self.wheel_hold.clear(np.array([i]))
        self._refresh_environment(np.array([i]))

    def _refresh_environment(self, index: np.ndarray) -> None:
        s, p = self.state, self.plant
        t = s.start_offset_s[index] + s.t_s[index]
        r, v = p.orbit.state(s.M0_rad[index], t)
        tj = self.epoch_j2000_s + t
        sun, _ = sun_direction_N(tj)
        s.r_N[index], s.v_N[index], s.sun_N[index] = r, v, sun
        s.sunlit[index] = sunlit_cylindrical(r, sun)
        s.B_N[index] = magnetic_field_N(r, tj)

    # --------------------------------------------------------------------------------- advance
    def advance(self, action: np.ndarray) -> StepOutcome:
        """Hold each copy's action for one decision interval (see :mod:`twin.engines.base`)."""
        if self.perturbation is not None:
            self._apply_faults()
        if self.use_kernel:
            return self._advance_kernel(action)
        s, p = self.state, self.plant
        action = np.asarray(action, dtype=np.int64)
        n = self.n
        changed = action != s.action
        if changed.any():
            s.hold_BN[changed] = s.BN[changed]
        kind = p.action_kind[action]
        out = StepOutcome(
            failure=np.zeros(n, dtype=np.int64),
            failure_time_s=np.full(n, np.nan),
            magnetorquer_energy_J=np.zeros(n),
            slew_angle_rad=np.zeros(n),
        )
        # Environment at every sample time of the interval, in one call.
        t_orb = (s.start_offset_s + s.t_s)[:, None] + self._offsets[None, :]
        r, v = p.orbit.interval_states(s.M0_rad, s.start_offset_s + s.t_s, self._offsets,
                                       self._orbit_nodes)
        tj = self.epoch_j2000_s + t_orb
        sun, dist = sun_direction_N(tj)
        lit = sunlit_cylindrical(r, sun)
        radius = np.sqrt(np.sum(r * r, axis=-1))
        low = radius < p.min_radius_m
        if low.any():
            first = np.argmax(low, axis=1)
            hit = low.any(axis=1)
            out.failure[hit] = ALTITUDE_LOW
            out.failure_time_s[hit] = s.t_s[hit] + self._offsets[first[hit]]
        env = _Env(r=r, v=v, sun=sun, flux=solar_flux(dist), lit=lit, tj=tj, mid=self._mid)
        if self.fidelity == "high":
            self._advance_high(action, kind, env, out)
        else:
            self._advance_fast(action, kind, env, out)
        # End-of-interval environment (the last sample is the interval's end).
        s.t_s += self.interval_s
        s.r_N[:] = r[:, -1]
        s.v_N[:] = v[:, -1]
        s.sun_N[:] = sun[:, -1]
        s.sunlit[:] = lit[:, -1]
        s.B_N[:] = magnetic_field_N(r[:, -1], tj[:, -1])
        s.action[:] = action
        return out

    def _apply_faults(self) -> None:
        """The faults due at this interval's start (twin.uncertainty): a stopped wheel seizes."""
        pert, s = self.perturbation, self.state
        wheel, _ = pert.due_faults(s.t_s)
        if len(wheel):
            pert.seize(s.omega_B, s.wheel_speeds, wheel)

    def _panel_gain(self) -> np.ndarray:
        """[m**2] Panel gains over this interval: the plant's (P,), or per copy (n, P)."""
        if self.perturbation is None:
            return self.plant.panel_gain
        return self.perturbation.panel_gain(self.state.t_s)

    def _panel_power(self, sun_B: np.ndarray, gain: np.ndarray) -> np.ndarray:
        p = self.plant
        if gain.ndim == 1:
            return panel_power(sun_B, p.panel_normals, gain, 1.0)
        return np.sum(np.maximum(sun_B @ p.panel_normals.T, 0.0) * gain, axis=-1)

    def _lock_dead_wheels(
        self, Omega: np.ndarray, Omega_new: np.ndarray, omega_new: np.ndarray,
        BN_new: np.ndarray, dt: float,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A stopped wheel keeps its speed (zero): the momentum the substep gave it stays in the
        body, whose extra rate also turns it over the substep (the guidance cannot hold an axis
        without its wheel). Returns the new wheel speeds, body rate and DCM."""
        pert = self.perturbation
        if pert is None or not (pert.wheel_live < 1.0).any():
            return Omega_new, omega_new, BN_new
        dO = np.where(pert.wheel_live < 1.0, Omega_new - Omega, 0.0)
        extra = (dO @ self._G.T) / self._J
        theta = extra * dt
        angle = np.sqrt(np.sum(theta * theta, axis=-1))
        axis = theta / np.maximum(angle, 1e-300)[:, None]
        return Omega_new - dO, omega_new + extra, frame_rotation(axis, angle) @ BN_new

    def _per_copy_arguments(self) -> tuple:
        """Each copy's drawn spacecraft as the kernels' trailing arguments (the plant's values
        repeated when nothing is uncertain)."""
        pert, p, n = self.perturbation, self.plant, self.n

        def arr(x):
            return np.ascontiguousarray(x, dtype=np.float64)

        if pert is None:
            return (arr(np.tile(p.inertia, (n, 1))), arr(np.tile(p.constant_torque, (n, 1))),
                    arr(np.tile(p.residual_dipole, (n, 1))), arr(np.tile(p.panel_gain, (n, 1))),
                    arr(np.full(n, p.capacity_J)), arr(np.ones((n, p.n_wheels))),
                    arr(np.ones((n, len(p.rod_max)))))
        return (pert.inertia, pert.constant_torque, pert.residual_dipole, None,
                pert.capacity_J, pert.wheel_live, pert.rod_live)

    def _kernel_copies(self) -> tuple:
        if self.perturbation is None:
            return self._per_copy + self._battery
        args = list(self._per_copy)
        args[3] = np.ascontiguousarray(self._panel_gain())
        return tuple(args) + self._battery

    def _charge_acceptance(self, charge_J: np.ndarray, dt_s: float) -> np.ndarray:
        """[W] The most power each copy's battery accepts over ``dt_s`` (CC-CV)."""
        soc, ocv, R, V_cv, I_cc, scale = self._battery
        return charge_acceptance_W(charge_J, self._capacity, dt_s, self.plant.eta_charge, soc,
                                   ocv, R * scale, V_cv, I_cc)

    # -------------------------------------------------------------------- fast path, compiled
    def _kernel_arguments(self) -> tuple:
        """The plant and settings as :func:`twin.engines.fast_kernel.advance_fast` takes them."""
        p, o = self.plant, self.plant.orbit
        f64 = np.float64
        orbit = np.array([o.a_m, o.e, o.i_rad, o.raan_rad, o.argp_rad, o.raan_rate, o.argp_rate,
                          o.mean_motion, o.j2], dtype=f64)

        def arr(x, dtype=f64):
            return np.ascontiguousarray(x, dtype=dtype)

        return (
            orbit, f64(self.epoch_j2000_s), f64(p.min_radius_m), arr(self._offsets),
            self.k_sub, self.m_samples, f64(self.interval_s),
            arr(p.action_kind, np.int64), arr(p.action_pointing, np.int64),
            arr(p.action_panel, np.int64), arr(p.action_slew_rate),
            arr(p.inertia), arr(p.constant_torque), bool(p.gravity_gradient),
            arr(p.residual_dipole), bool(p.residual_dipole_on),
            arr(self._G), arr(p.wheel_pinv), arr(p.wheel_axes), arr(p.wheel_max_speed),
            arr(self._half_Js_over_eff), f64(self._wheel_base_W),
            arr(p.panel_normals), arr(p.panel_gain), bool(self._has_rods),
            arr(p.rod_axes.reshape(-1, 3)), arr(p.rod_pinv.reshape(-1, 3)), arr(p.rod_max),
            arr(p.rod_power), arr(p.thruster_torque_max), f64(p.thruster_power),
            f64(p.desat_gain), f64(p.K), f64(p.P), f64(self._mrp_decay), f64(p.capacity_J),
            f64(p.eta_charge), f64(p.eta_discharge), f64(p.load_base), f64(p.load_adcs),
            f64(p.load_payload), f64(p.load_desat), f64(DRIFT_MAX_ANGLE), f64(DRIFT_MAX_SPLITS),
            f64(self.wheel_hold.hold_s),
            arr(self._orbit_nodes), arr(self._sample_segment, np.int64), arr(self._sample_x),
        )

    def _high_kernel_arguments(self) -> tuple:
        """The plant as :func:`twin.engines.high_kernel.advance_high` takes it."""
        from twin.engines.high_kernel import pack_plant

        return pack_plant(self)

    def _advance_kernel(self, action: np.ndarray) -> StepOutcome:
        s, n = self.state, self.n
        out = StepOutcome(
            failure=np.zeros(n, dtype=np.int64),
            failure_time_s=np.full(n, np.nan),
            magnetorquer_energy_J=np.zeros(n),
            slew_angle_rad=np.zeros(n),
        )
        if self.fidelity == "high":
            from twin.engines.high_fidelity import flight_memory
            from twin.engines.high_kernel import advance_high

            mem = flight_memory(self)
            advance_high(
                np.ascontiguousarray(action, dtype=np.int64), s.t_s, s.start_offset_s, s.M0_rad,
                s.BN, s.hold_BN, s.omega_B, s.wheel_speeds, s.charge_J, s.battery_power_W,
                s.r_N, s.v_N, s.sun_N, s.sunlit, s.B_N, s.action, out.failure,
                out.failure_time_s, out.magnetorquer_energy_J, self.wheel_hold.since_s,
                mem.u_next, mem.sigma_BR_old, mem.has_old, mem.t_s, mem.action,
                *self._kernel_plant, *self._kernel_copies(),
            )
            return out
        from twin.engines.fast_kernel import advance_fast

        advance_fast(
            np.ascontiguousarray(action, dtype=np.int64), s.t_s, s.start_offset_s, s.M0_rad,
            s.BN, s.hold_BN, s.omega_B, s.wheel_speeds, s.charge_J, s.battery_power_W, s.r_N,
            s.v_N, s.sun_N, s.sunlit, s.B_N, s.action, out.failure, out.failure_time_s,
            out.magnetorquer_energy_J, out.slew_angle_rad, self.wheel_hold.since_s,
            *self._kernel_plant, *self._kernel_copies(),
        )
        return out

    # ------------------------------------------------------------------------------ fast path
    def _advance_fast(
        self, action: np.ndarray, kind: np.ndarray, env: _Env, out: StepOutcome
    ) -> None:
        s, p = self.state, self.plant
        drift = kind == 0
        any_drift, all_drift = bool(drift.any()), bool(drift.all())
        desat = kind == 2
        any_desat = bool(desat.any())
        dt = self.dt_sub
        rate = p.action_slew_rate[action]
        panel_B = p.panel_normals[p.action_panel[action]]
        pointing = p.action_pointing[action]
        loads = self._mode_loads(kind)
        J = self._J
        gain = self._panel_gain()
        sun_B_prev = matvec(s.BN, env.sun[:, env.mid[0]])
        gen_prev = self._panel_power(sun_B_prev, gain)
        B_all = magnetic_field_N(env.r[:, env.mid], env.tj[:, env.mid])
        lit_all = env.lit[:, : self.k_sub * self.m_samples].reshape(self.n, self.k_sub, -1).mean(-1)
        for j in range(self.k_sub):
            jm = env.mid[j]
            r_N, v_N, sun_N = env.r[:, jm], env.v[:, jm], env.sun[:, jm]
            B_N = B_all[:, j]
            BN, omega, Omega = s.BN, s.omega_B, s.wheel_speeds
            h_w = Omega @ self._G.T
            tau = self._disturbance(BN, r_N, B_N)
            mtq_W = np.zeros(self.n)
            if all_drift:
                BN_new, omega_new, Omega_new = self._drift(BN, omega, Omega, h_w, tau, dt)
            else:
                BN_c, omega_c, angle = self._guide(BN, pointing, panel_B, sun_N, r_N, v_N,
                                                   rate, dt, s.hold_BN)
                out.slew_angle_rad += np.where(drift, 0.0, angle)
                H_N = matTvec(BN, J * omega + h_w + tau * dt)
                hw_c = matvec(BN_c, H_N) - J * omega_c
                if any_desat:
                    B_B = matvec(BN_c, B_N)
                    tau_d, mtq_W = self._dump(hw_c, B_B)
                    tau_d = np.where(desat[:, None], tau_d, 0.0)
                    mtq_W = np.where(desat, mtq_W, 0.0)
                    hw_c = hw_c + tau_d * dt
                Omega_c = Omega + (hw_c - h_w) @ p.wheel_pinv.T
                omega_c = self._cut_off(Omega, Omega_c, omega_c)
                if any_drift:
                    BN_d, omega_d, Omega_d = self._drift(BN, omega, Omega, h_w, tau, dt)
                    BN_new = np.where(drift[:, None, None], BN_d, BN_c)
                    omega_new = np.where(drift[:, None], omega_d, omega_c)
                    Omega_new = np.where(drift[:, None], Omega_d, Omega_c)
                else:
                    BN_new, omega_new, Omega_new = BN_c, omega_c, Omega_c
            Omega_new, omega_new, BN_new = self._lock_dead_wheels(Omega, Omega_new, omega_new,
                                                                  BN_new, dt)
            gen_new = self._panel_power(matvec(BN_new, sun_N), gain)
            gen = (0.5 * env.flux[:, jm] * lit_all[:, j]) * (gen_prev + gen_new)
            gen_prev = gen_new
            mech_W = np.sum(
                np.maximum(self._half_Js_over_eff * (Omega_new**2 - Omega**2), 0.0), axis=-1
            ) / dt
            net = np.minimum(gen - loads - mech_W - mtq_W, self._charge_acceptance(s.charge_J, dt))
            s.charge_J, s.battery_power_W = battery_update(
                s.charge_J, net, dt, self._capacity, p.eta_charge, p.eta_discharge
            )
            out.magnetorquer_energy_J += mtq_W * dt
            s.BN, s.omega_B, s.wheel_speeds = BN_new, omega_new, Omega_new
            self._check(out, s.t_s + (j + 1) * dt)

    def _cut_off(self, Omega: np.ndarray, Omega_c: np.ndarray, omega_c: np.ndarray) -> np.ndarray:
        """The motor's cut-off on a controlled substep, as Basilisk applies it per tick
        (:func:`twin.engines.wheel_rule.cut_off`): a wheel at its limit at the substep's start
        does not take up momentum that would spin it faster; the body keeps it. Updates
        ``Omega_c`` in place; returns the body rate."""
        p = self.plant
        cut = (np.abs(Omega) >= p.wheel_max_speed) & (Omega * (Omega_c - Omega) > 0.0)
        if not cut.any():
            return omega_c
        excess = np.where(cut, Omega_c - Omega, 0.0) @ self._G.T  # [N*m*s] body axes
        Omega_c[cut] = Omega[cut]
        return omega_c + excess / self._J

    def _mode_loads(self, kind: np.ndarray) -> np.ndarray:
        p = self.plant
        return (
            p.load_base
            + self._wheel_base_W
            + np.where(kind != 0, p.load_adcs, 0.0)
            + np.where(kind == 3, p.load_payload, 0.0)
            + np.where(kind == 2, p.load_desat, 0.0)
        )

    def _disturbance(self, BN: np.ndarray, r_N: np.ndarray, B_N: np.ndarray) -> np.ndarray:
        p, pert = self.plant, self.perturbation
        torque = p.constant_torque if pert is None else pert.constant_torque
        dipole = p.residual_dipole if pert is None else pert.residual_dipole
        tau = np.broadcast_to(torque, (self.n, 3))
        if p.gravity_gradient:
            tau = tau + gravity_gradient_torque(matvec(BN, r_N), self._J)
        if p.residual_dipole_on:
            tau = tau + cross(np.broadcast_to(dipole, (self.n, 3)), matvec(BN, B_N))
        return tau

    def _dump(self, hw_B: np.ndarray, B_B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Dumping torque [N*m] and power [W] (magnetorquers, else thrusters)."""
        p = self.plant
        if self._has_rods:
            # a failed rod's limit is zero (its power is still per the declared limit)
            live = p.rod_max if self.perturbation is None else p.rod_max * self.perturbation.rod_live
            rods = magnetorquer_dipoles(hw_B, B_B, p.desat_gain, p.rod_pinv, live)
            return (
                magnetorquer_torque(rods, p.rod_axes, B_B),
                magnetorquer_power(rods, p.rod_max, p.rod_power),
            )
        tau = thruster_torque(hw_B, p.desat_gain, p.thruster_torque_max)
        duty = np.max(np.abs(tau) / np.maximum(p.thruster_torque_max, 1e-30), axis=-1)
        return tau, duty * p.thruster_power

    def _guide(
        self, BN: np.ndarray, pointing: np.ndarray, panel_B: np.ndarray, sun_N: np.ndarray,
        r_N: np.ndarray, v_N: np.ndarray, rate: np.ndarray, dt: float, hold_BN: np.ndarray,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Slew-at-rate-then-hold guidance: new DCM, body rate, and the angle turned."""
        sun_B = matvec(BN, sun_N)
        axis, angle = slew_axis_angle(panel_B, sun_B)
        omega_ref = np.zeros_like(sun_B)
        nadir = pointing == 2
        inertial = pointing == 3
        if nadir.any() or inertial.any():
            C_t = np.where(nadir[:, None, None], nadir_dcm(r_N, v_N), hold_BN)
            ax2, an2 = dcm_error_axis_angle(C_t @ np.swapaxes(BN, -1, -2))
            other = (nadir | inertial)[:, None]
            axis = np.where(other, ax2, axis)
            angle = np.where(other[:, 0], an2, angle)
            w_N = cross(r_N, v_N) / np.sum(r_N * r_N, axis=-1, keepdims=True)
            omega_ref = np.where(nadir[:, None], matvec(C_t, w_N), 0.0)
        # The MRP loop, quasi-static (inertia neglected): P dphi/dt = -K tan(phi/4), solved
        # exactly: sin(phi/4) decays as exp(-K t / 4P); the slew rate limit caps the step.
        p = self.plant
        left = 4.0 * np.arcsin(np.sin(angle / 4.0) * self._mrp_decay)
        step = np.minimum(angle - left, rate * dt)
        BN_new = frame_rotation(axis, step) @ BN
        rest = angle - step
        w = np.minimum(p.K / p.P * np.tan(rest / 4.0), rate)
        omega = w[:, None] * axis + omega_ref
        return BN_new, omega, step

    def _drift(
        self, BN: np.ndarray, omega: np.ndarray, Omega: np.ndarray, h_w: np.ndarray,
        tau: np.ndarray, dt: float,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Free gyrostat over ``dt`` (see the module docstring).

        With ``H`` frozen over a split, ``J d(omega)/dt = H x omega`` is linear: ``z = J^(1/2)
        omega`` rotates about ``u = J^(1/2) H / sqrt(det J)`` at rate ``|u|`` (since ``M^T [v x]
        M = det(M) [M^-1 v x]``). That solves the fast nutation the wheels' momentum causes
        exactly, conserves the kinetic energy, and gives ``integral(omega dt)`` in closed form
        for the attitude. The split length follows ``|omega|`` only.
        """
        p = self.plant
        J = self._J
        sJ = np.sqrt(J)
        det = math.sqrt(float(np.prod(J))) if J.ndim == 1 else np.sqrt(np.prod(J, axis=-1))[:, None]
        omega0 = omega
        omega = omega + tau * (dt / J)  # torque kick
        splits = np.clip(np.ceil(np.max(np.abs(omega), axis=-1) * dt / DRIFT_MAX_ANGLE), 1,
                         DRIFT_MAX_SPLITS)
        h = dt / splits
        q = dcm_to_quaternion(BN)
        for it in range(int(np.max(splits))):
            h_it = np.where(splits > it, h, 0.0)
            H = J * omega + h_w
            u = sJ * H / det
            un = np.maximum(np.sqrt(np.sum(u * u, axis=-1)), 1e-300)
            uh = u / un[:, None]
            z = sJ * omega
            z_par = np.sum(uh * z, axis=-1, keepdims=True) * uh
            z_perp = z - z_par
            uz = cross(uh, z)
            a = un * h_it
            ca, sa = np.cos(a)[:, None], np.sin(a)[:, None]
            z_int = h_it[:, None] * z_par + (sa * z_perp + (1.0 - ca) * uz) / un[:, None]
            omega = (z_par + ca * z_perp + sa * uz) / sJ
            theta = z_int / sJ
            angle = np.sqrt(np.sum(theta * theta, axis=-1))
            dq = np.empty((len(angle), 4))
            dq[:, 0] = np.cos(0.5 * angle)
            dq[:, 1:] = theta * (np.sin(0.5 * angle) / np.maximum(angle, 1e-300))[:, None]
            q = quaternion_compose(dq, q)
        q /= np.sqrt(np.sum(q * q, axis=-1, keepdims=True))
        Omega_new = Omega - (omega - omega0) @ p.wheel_axes.T
        return quaternion_to_dcm(q), omega, Omega_new

    def _check(self, out: StepOutcome, t_s: np.ndarray) -> None:
        s, p = self.state, self.plant
        alive = out.failure == 0
        empty = alive & (s.charge_J <= 0.0)
        wheel = self.wheel_hold.check(s.wheel_speeds, p.wheel_max_speed, t_s, alive)
        for mask, code in ((empty, BATTERY_DEPLETED), (wheel & ~empty, WHEEL_SPEED_LIMIT)):
            if mask.any():
                out.failure[mask] = code
                out.failure_time_s[mask] = t_s[mask]

    # ------------------------------------------------------------------------------ high path
    def _advance_high(
        self, action: np.ndarray, kind: np.ndarray, env: _Env, out: StepOutcome
    ) -> None:
        from twin.engines.high_fidelity import advance_high

        advance_high(self, action, kind, out)


@dataclass(frozen=True)
class _Env:
    """The environment sampled over one interval, shape (n, K+1, ...): the K sample times of
    the fast fidelity's substeps and the interval's end.

    Attributes:
        r: [m] Position, inertial axes.
        v: [m/s] Velocity, inertial axes.
        sun: Unit Sun direction, inertial axes.
        flux: [W/m**2] Solar irradiance.
        lit: 1.0 sunlit, 0.0 in the shadow.
        tj: [s] Time since J2000.
        mid: Sample index of each substep's midpoint, shape (k_sub,).
    """

    r: np.ndarray
    v: np.ndarray
    sun: np.ndarray
    flux: np.ndarray
    lit: np.ndarray
    tj: np.ndarray
    mid: np.ndarray


__all__ = ["NativeEngine"]
