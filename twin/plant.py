"""The spacecraft's parameters as arrays, read once from the mission file (SI floats).

Engines read :class:`Plant` instead of the pydantic tree in their inner loops.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from schemas.mission import MissionConfig
from twin.physics.orbit import OrbitModel

#: Pointing codes per action: 0 none (drift), 1 sun, 2 nadir, 3 inertial hold.
POINTING_CODES = {None: 0, "sun": 1, "nadir": 2, "inertial": 3}
KIND_CODES = {"drift": 0, "charge": 1, "desaturate": 2, "payload": 3}


@dataclass(frozen=True)
class Plant:
    """Everything an engine needs, as arrays.

    Attributes:
        inertia: [kg*m**2] Principal moments (body axes are principal).
        wheel_axes: Wheel spin axes as rows, shape (W, 3).
        wheel_Js: [kg*m**2] Rotor inertias, shape (W,).
        wheel_max_speed: [rad/s] Speed limits, shape (W,).
        wheel_max_torque: [N*m] Torque limits, shape (W,).
        wheel_base_power: [W] Per-wheel electrical base power, shape (W,).
        wheel_efficiency: Electrical-to-mechanical efficiency, shape (W,).
        wheel_pinv: Minimum-norm map from body momentum to wheel speeds, shape (W, 3).
        rod_axes: Magnetorquer axes as rows, shape (M, 3).
        rod_max: [A*m**2] Largest dipole per rod, shape (M,).
        rod_power: [W] Power per rod at full dipole, shape (M,).
        rod_pinv: Minimum-norm map from body dipole to rod dipoles, shape (M, 3).
        thruster_torque_max: [N*m] Largest dumping torque per body axis from thrusters (3,).
        thruster_power: [W] Power of all thrusters firing.
        panel_normals: Panel normals as rows, shape (P, 3).
        panel_gain: [m**2] Area times efficiency per panel, shape (P,).
        residual_dipole: [A*m**2] Body residual dipole.
        constant_torque: [N*m] Constant body disturbance torque.
        gravity_gradient: Include the gravity-gradient torque.
        residual_dipole_on: Include the residual dipole torque.
        capacity_J: [J] Battery capacity.
        eta_charge: Charge efficiency.
        eta_discharge: Discharge efficiency.
        load_base / load_adcs / load_payload / load_desat: [W] Loads per mode.
        K / P: [N*m], [N*m*s] MRP feedback gains.
        desat_gain: [1/s] Momentum-dumping gain.
        action_kind / action_pointing: Codes per action (see KIND_CODES, POINTING_CODES).
        action_panel: Index of the panel each Sun-pointing action aims, per action.
        action_slew_rate: [rad/s] Slew-rate limit per action.
        orbit: Mean elements and J2 rates.
        min_radius_m: [m] Failure below this orbital radius.
    """

    inertia: np.ndarray
    wheel_axes: np.ndarray
    wheel_Js: np.ndarray
    wheel_max_speed: np.ndarray
    wheel_max_torque: np.ndarray
    wheel_base_power: np.ndarray
    wheel_efficiency: np.ndarray
    wheel_pinv: np.ndarray
    rod_axes: np.ndarray
    rod_max: np.ndarray
    rod_power: np.ndarray
    rod_pinv: np.ndarray
    thruster_torque_max: np.ndarray
    thruster_power: float
    panel_normals: np.ndarray
    panel_gain: np.ndarray
    residual_dipole: np.ndarray
    constant_torque: np.ndarray
    gravity_gradient: bool
    residual_dipole_on: bool
    capacity_J: float
    eta_charge: float
    eta_discharge: float
    load_base: float
    load_adcs: float
    load_payload: float
    load_desat: float
    K: float
    P: float
    desat_gain: float
    action_kind: np.ndarray
    action_pointing: np.ndarray
    action_panel: np.ndarray
    action_slew_rate: np.ndarray
    orbit: OrbitModel
    min_radius_m: float

    @property
    def n_wheels(self) -> int:
        return len(self.wheel_Js)

    @property
    def wheel_matrix(self) -> np.ndarray:
        """[kg*m**2] ``G Js``: body momentum per unit wheel speed, shape (3, W)."""
        return self.wheel_axes.T * self.wheel_Js

    @cached_property
    def wheel_capacity(self) -> float:
        """[N*m*s] The smallest wheel's momentum at its maximum speed."""
        return float(np.min(self.wheel_Js * self.wheel_max_speed))

    @cached_property
    def _wheel_matrix_T(self) -> np.ndarray:
        return np.ascontiguousarray(self.wheel_matrix.T)

    def momentum_level(self, omega_B: np.ndarray, wheel_speeds: np.ndarray) -> np.ndarray:
        """``|J omega + G Js Omega| / wheel_capacity``: the total angular momentum, body and
        wheels, that the wheels must hold once control resumes (a slew can put all of it on one
        wheel), per the smallest wheel's capacity."""
        h_B = self.inertia * omega_B + wheel_speeds @ self._wheel_matrix_T
        return np.sqrt(np.sum(h_B * h_B, axis=-1)) / self.wheel_capacity

    @classmethod
    def from_mission(cls, mission: MissionConfig) -> Plant:
        from schemas.orbit import R_EARTH

        wheels = mission.reaction_wheels
        axes = np.array([w.axis_B for w in wheels])
        Js = np.array([w.inertia for w in wheels])
        rods = mission.magnetorquers
        rod_axes = np.array([m.axis_B for m in rods]).reshape(-1, 3)
        thr_torque = np.zeros(3)
        for t in mission.thrusters:
            arm = np.cross(np.array(t.position_B), np.array(t.direction_B) * t.max_thrust)
            thr_torque = np.maximum(thr_torque, np.abs(arm))
        panels = mission.solar_panels
        largest = int(np.argmax([p.area * p.efficiency for p in panels]))
        names = [p.name for p in panels]
        return cls(
            inertia=np.diag(mission.spacecraft.inertia_B).copy(),
            wheel_axes=axes,
            wheel_Js=Js,
            wheel_max_speed=np.array([w.max_speed for w in wheels]),
            wheel_max_torque=np.array([w.max_torque for w in wheels]),
            wheel_base_power=np.array([w.base_power for w in wheels]),
            wheel_efficiency=np.array([w.efficiency for w in wheels]),
            wheel_pinv=np.linalg.pinv(axes.T * Js),
            rod_axes=rod_axes,
            rod_max=np.array([m.max_dipole for m in rods]),
            rod_power=np.array([m.power for m in rods]),
            rod_pinv=np.linalg.pinv(rod_axes.T) if len(rods) else np.zeros((0, 3)),
            thruster_torque_max=thr_torque,
            thruster_power=float(sum(t.power for t in mission.thrusters)),
            panel_normals=np.array([p.normal_B for p in panels]),
            panel_gain=np.array([p.area * p.efficiency for p in panels]),
            residual_dipole=np.array(mission.spacecraft.residual_dipole_B),
            constant_torque=np.array(mission.disturbances.constant_torque_B),
            gravity_gradient=mission.disturbances.gravity_gradient,
            residual_dipole_on=mission.disturbances.residual_dipole,
            capacity_J=mission.battery.capacity,
            eta_charge=mission.battery.charge_efficiency,
            eta_discharge=mission.battery.discharge_efficiency,
            load_base=mission.loads.base,
            load_adcs=mission.loads.adcs,
            load_payload=mission.loads.payload,
            load_desat=mission.loads.desaturation,
            K=mission.control.K,
            P=mission.control.P,
            desat_gain=mission.control.desat_gain,
            action_kind=np.array([KIND_CODES[a.kind] for a in mission.actions]),
            action_pointing=np.array(
                [POINTING_CODES[a.resolved_pointing] for a in mission.actions]
            ),
            action_panel=np.array(
                [names.index(a.panel) if a.panel else largest for a in mission.actions]
            ),
            action_slew_rate=np.array(
                [a.slew_rate or mission.control.max_slew_rate for a in mission.actions]
            ),
            orbit=OrbitModel.from_orbit(mission.orbit),
            min_radius_m=R_EARTH + mission.orbit.min_altitude,
        )
