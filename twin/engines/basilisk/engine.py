"""The Basilisk engine: ``n`` Basilisk simulations behind :class:`twin.engines.base.Engine`.

Initial conditions are drawn exactly as the native engine draws them (same generator calls, so
the same seed gives the same start on both engines): a :class:`~twin.engines.native.NativeEngine` does
the drawing and its state seeds a fresh :class:`~twin.engines.basilisk.sim.BasiliskSim` per copy
at every reset. Observation, reward, failure bookkeeping and ``info`` stay in the shared env
code.

Failures are checked at every Basilisk step (``twin.integrator_step`` is not used: the dynamics
and flight software run at 1 s, or 0.5 s at ``twin.fidelity: high``); the first check to fire
in an interval is reported with its time, ties in the order of :data:`twin.state.FAILURES`.
"""

from __future__ import annotations

from collections.abc import Sequence
from datetime import timedelta
from typing import TYPE_CHECKING

import numpy as np

from schemas.errors import ConfigError, Problem
from schemas.mission import MissionConfig
from twin.engines.base import StepOutcome
from twin.engines.wheel_rule import WheelHold
from twin.physics.attitude import dcm_error_axis_angle, dcm_to_mrp, mrp_to_dcm
from twin.state import ALTITUDE_LOW, BATTERY_DEPLETED, WHEEL_SPEED_LIMIT, BatchState, SatState

if TYPE_CHECKING:  # sim imports Basilisk, which is optional: only when an engine is built
    from twin.engines.basilisk.sim import BasiliskSim, Interval

#: [s] Basilisk dynamics and flight-software step per fidelity.
STEP_S = {"fast": 1.0, "high": 0.5}


def require_basilisk(where: str = "twin.engine") -> None:
    """Raise a :class:`ConfigError` with the install hint when Basilisk cannot be imported."""
    try:
        import Basilisk  # noqa: F401
    except ImportError as exc:
        raise ConfigError(
            [
                Problem(
                    "twin engine",
                    where,
                    "engine 'basilisk' needs the optional Basilisk extra, which is not installed "
                    f"({exc}); install it with: pip install -e \".[basilisk]\" (PyPI bsk), or use "
                    "twin.engine=native",
                )
            ]
        ) from exc


def require_supported(mission: MissionConfig) -> None:
    """Raise a :class:`ConfigError` for what this engine does not model: momentum dumping with
    thrusters (the native engines dump with thrusters when a mission has no magnetorquers) and
    actuator faults (``uncertainty.faults``)."""
    faults = mission.uncertainty.faults
    for name in ("wheel_stops", "rod_fails"):
        if getattr(faults, name) is not None:
            raise ConfigError([Problem(
                f"mission {mission.name!r}", f"uncertainty.faults.{name}",
                "engine 'basilisk' does not model actuator faults (its wheel and rod effectors "
                "take no fault mid-run); fly them on twin.engine=native, or leave the faults "
                "out of the section for this engine")])
    desaturates = any(a.kind == "desaturate" for a in mission.actions)
    if desaturates and mission.thrusters and not mission.magnetorquers:
        raise ConfigError(
            [
                Problem(
                    f"mission {mission.name!r}",
                    "thrusters",
                    "engine 'basilisk' dumps momentum with magnetorquers only, and this mission "
                    f"desaturates with {len(mission.thrusters)} thruster(s) and no "
                    "magnetorquers, so its desaturate would dump nothing; use twin.engine=native "
                    "or give the mission magnetorquers",
                )
            ]
        )


class BasiliskEngine:
    """``n`` copies of one mission, each its own Basilisk simulation (see the module docstring).

    Args:
        mission: The mission.
        n: Number of copies.
        duration_s: [s] Episode length (sets the random-start window, as on the native engine).
    """

    def __init__(self, mission: MissionConfig, n: int, duration_s: float):
        require_basilisk()
        require_supported(mission)
        from twin.engines.native import NativeEngine

        self.mission = mission
        self.n = n
        self.interval_s = float(mission.episode.decision_interval)
        self.dt_s = STEP_S[mission.twin.fidelity]
        self._drawer = NativeEngine(mission, n, duration_s)
        #: Each copy's drawn spacecraft (the drawer draws it at reset); None: the mission's.
        self.perturbation = self._drawer.perturbation
        self.state = BatchState.zeros(n, len(mission.reaction_wheels))
        self.wheel_max_speed = np.array([w.max_speed for w in mission.reaction_wheels])
        self.min_radius_m = self._drawer.plant.min_radius_m
        self._kinds = [a.kind for a in mission.actions]
        self._sims: list[BasiliskSim | None] = [None] * n
        self._t0_s = np.zeros(n)  # [s] each copy's t_s when its simulation was built
        self.wheel_hold = WheelHold(n, len(mission.reaction_wheels),
                                    mission.episode.failure.wheel_speed_limit.hold)

    # --------------------------------------------------------------------------------- set-up
    def _build(self, i: int) -> None:
        from twin.engines.basilisk.sim import BasiliskSim, InitialState

        s = self.state
        epoch = self.mission.orbit.epoch_utc + timedelta(
            seconds=float(s.start_offset_s[i] + s.t_s[i])
        )
        init = InitialState(
            epoch=epoch,
            r_BN_N=s.r_N[i].copy(),
            v_BN_N=s.v_N[i].copy(),
            sigma_BN=dcm_to_mrp(s.BN[i]),
            omega_BN_B=s.omega_B[i].copy(),
            wheel_speeds=s.wheel_speeds[i].copy(),
            battery_charge_J=float(s.charge_J[i]),
        )
        pert = self.perturbation
        mission = self.mission if pert is None else pert.mission_of(i)
        self._sims[i] = BasiliskSim(mission, init, dt_s=self.dt_s)
        self._t0_s[i] = float(s.t_s[i])
        self._refresh(i)

    def _refresh(self, i: int) -> None:
        sim, s = self._sims[i], self.state
        now = sim.read()
        s.r_N[i], s.v_N[i] = now["r_BN_N"], now["v_BN_N"]
        s.BN[i] = now["BN"]
        s.omega_B[i] = now["omega_BN_B"]
        s.wheel_speeds[i] = now["wheel_speeds"]
        s.charge_J[i] = now["battery_charge_J"]
        s.sun_N[i] = now["sun_N"]
        s.sunlit[i] = now["shadow_factor"]
        s.B_N[i] = now["B_N"]

    def reset(self, index: np.ndarray, rngs: Sequence[np.random.Generator]) -> None:
        """Fresh initial conditions for the copies in ``index`` (drawn as the native engine does)."""
        index = np.asarray(index, dtype=int)
        self._drawer.reset(index, rngs)
        d, s = self._drawer.state, self.state
        for name, value in vars(d).items():
            getattr(s, name)[index] = value[index]
        self.wheel_hold.clear(index)
        for i in index:
            self._build(int(i))

    def set_state(self, i: int, state: SatState) -> None:
        """Overwrite copy ``i`` with ``state`` (its position and velocity are used as given)."""
        self._drawer.set_state(i, state)
        d, s = self._drawer.state, self.state
        for name, value in vars(d).items():
            getattr(s, name)[i] = value[i]
        s.r_N[i] = np.asarray(state.r_BN_N, dtype=float)
        s.v_N[i] = np.asarray(state.v_BN_N, dtype=float)
        s.BN[i] = mrp_to_dcm(np.asarray(state.sigma_BN, dtype=float))
        s.hold_BN[i] = s.BN[i]
        self.wheel_hold.clear(np.array([i]))
        self._build(i)
        if state.action >= 0:
            self._sims[i].apply(int(state.action))
        s.action[i] = state.action

    # -------------------------------------------------------------------------------- advance
    def advance(self, action: np.ndarray) -> StepOutcome:
        """Hold each copy's action for one decision interval (see :mod:`twin.engines.base`)."""
        s = self.state
        action = np.asarray(action, dtype=np.int64)
        out = StepOutcome(
            failure=np.zeros(self.n, dtype=np.int64),
            failure_time_s=np.full(self.n, np.nan),
            magnetorquer_energy_J=np.zeros(self.n),
            slew_angle_rad=np.zeros(self.n),
        )
        for i in range(self.n):
            sim = self._sims[i]
            a = int(action[i])
            if a != s.action[i]:
                s.hold_BN[i] = s.BN[i]
            BN_before = s.BN[i].copy()
            t_before = float(s.t_s[i])
            if self.perturbation is not None and self.perturbation.degradation[i] > 0.0:
                self._degrade(i)
            sim.apply(a)
            interval = sim.run(self.interval_s)
            out.magnetorquer_energy_J[i] = interval.magnetorquer_energy_J
            code, when = self._first_failure(interval, i)
            if code:
                out.failure[i] = code
                out.failure_time_s[i] = self._t0_s[i] + when
            self._refresh(i)
            s.battery_power_W[i] = interval.battery_power_W
            s.t_s[i] = t_before + self.interval_s
            s.action[i] = a
            if self._kinds[a] != "drift":
                _, angle = dcm_error_axis_angle(s.BN[i] @ BN_before.T)
                out.slew_angle_rad[i] = float(angle)
        return out

    def _degrade(self, i: int) -> None:
        """Copy ``i``'s panel efficiencies over the coming interval (``uncertainty.panel_degradation``)."""
        gain = self.perturbation.panel_gain(self.state.t_s)[i]
        for panel, sp, g in zip(self._sims[i].panels, self.mission.solar_panels, gain, strict=True):
            panel.panelEfficiency = float(g / sp.area)

    def _first_failure(self, interval: Interval, i: int) -> tuple[int, float]:
        """The first failure code in copy ``i``'s interval and its simulation time [s] (0 if
        none); the wheel rule's clocks run on the copy's ``t_s``."""
        k = self.wheel_hold.first(i, interval.wheel_speeds, self.wheel_max_speed,
                                  self._t0_s[i] + interval.t_s)
        wheel = np.arange(len(interval.t_s)) == k
        checks = (
            (BATTERY_DEPLETED, interval.charge_J <= 0.0),
            (WHEEL_SPEED_LIMIT, wheel),
            (ALTITUDE_LOW, interval.radius_m < self.min_radius_m),
        )
        best, when = 0, np.inf
        for code, fired in checks:
            if fired.any():
                t = float(interval.t_s[int(np.argmax(fired))])
                if t < when:
                    best, when = code, t
        return best, (when if best else 0.0)
