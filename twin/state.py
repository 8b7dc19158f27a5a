"""The twin's state: :class:`SatState` for one spacecraft, :class:`BatchState` for a batch.

Both carry SI values only. ``SatState`` is what telemetry generation and validation read
(``env.unwrapped.state``, ``vec_env.get_state(i)``); ``BatchState`` is what engines update in
array operations (leading axis = copy).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from datetime import datetime, timedelta

import numpy as np

from twin.physics.attitude import dcm_to_mrp, dcm_to_rpy

FAILURES: tuple[str | None, ...] = (None, "battery_depleted", "wheel_speed_limit", "altitude_low")
"""Failure codes: index 0 is alive; the others name the check that fired."""
BATTERY_DEPLETED, WHEEL_SPEED_LIMIT, ALTITUDE_LOW = 1, 2, 3


@dataclass(frozen=True)
class SatState:
    """One spacecraft's state at ``sim_time_s``.

    Attributes:
        sim_time_s: [s] Simulated time since reset.
        epoch: UTC time at ``sim_time_s = 0`` (the mission epoch plus the episode's random start).
        r_BN_N: [m] Position, inertial axes.
        v_BN_N: [m/s] Velocity, inertial axes.
        sigma_BN: MRPs of the body frame relative to inertial (short set).
        omega_BN_B: [rad/s] Body rate, body axes.
        wheel_speeds: [rad/s] Wheel speeds relative to the body, one per wheel.
        battery_charge_J: [J] Stored energy.
        battery_capacity_J: [J] Capacity.
        battery_power_W: [W] Net power into the battery (+ charging, - discharging).
        sun_B: Unit Sun direction, body axes.
        eclipse: True in the Earth's shadow.
        shadow_factor: 1.0 sunlit, 0.0 in umbra.
        B_B: [T] Earth's magnetic field, body axes.
        action: Index of the macro action that produced this state (-1 after reset).
        BN: The DCM ``[BN]``.
        wheel_max_speed: [rad/s] Each wheel's speed limit.
        failure: None, or the failure check that fired during the last step.
    """

    sim_time_s: float
    epoch: datetime
    r_BN_N: np.ndarray
    v_BN_N: np.ndarray
    sigma_BN: np.ndarray
    omega_BN_B: np.ndarray
    wheel_speeds: np.ndarray
    battery_charge_J: float
    battery_capacity_J: float
    battery_power_W: float
    sun_B: np.ndarray
    eclipse: bool
    shadow_factor: float
    B_B: np.ndarray
    action: int
    BN: np.ndarray = field(repr=False)
    wheel_max_speed: np.ndarray = field(repr=False)
    failure: str | None = None

    @property
    def battery_charge_fraction(self) -> float:
        return self.battery_charge_J / self.battery_capacity_J

    @property
    def wheel_speed_fraction(self) -> np.ndarray:
        return self.wheel_speeds / self.wheel_max_speed

    @property
    def attitude_rpy(self) -> np.ndarray:
        """[rad] ``(roll, pitch, yaw)``, 3-2-1 sequence, ``[BN] = R1(roll) R2(pitch) R3(yaw)``."""
        return dcm_to_rpy(self.BN)

    @property
    def utc(self) -> datetime:
        """UTC time of this state."""
        return self.epoch + timedelta(seconds=self.sim_time_s)


@dataclass
class BatchState:
    """A batch of spacecraft states, updated in place by an engine (leading axis = copy).

    Attributes mirror :class:`SatState`; ``start_offset_s`` [s] is each copy's start after the
    mission epoch (the episode's random start), ``M0_rad`` [rad] its mean anomaly at the
    mission epoch, ``sunlit`` its shadow factor (1.0 sunlit, 0.0 in umbra) and ``hold_BN`` the
    attitude an inertial hold keeps.
    """

    t_s: np.ndarray
    start_offset_s: np.ndarray
    M0_rad: np.ndarray
    r_N: np.ndarray
    v_N: np.ndarray
    BN: np.ndarray
    omega_B: np.ndarray
    wheel_speeds: np.ndarray
    charge_J: np.ndarray
    battery_power_W: np.ndarray
    sun_N: np.ndarray
    sunlit: np.ndarray
    B_N: np.ndarray
    action: np.ndarray
    hold_BN: np.ndarray

    @classmethod
    def zeros(cls, n: int, n_wheels: int) -> BatchState:
        eye = np.broadcast_to(np.eye(3), (n, 3, 3)).copy()
        z3 = np.zeros((n, 3))
        return cls(
            t_s=np.zeros(n),
            start_offset_s=np.zeros(n),
            M0_rad=np.zeros(n),
            r_N=z3.copy(),
            v_N=z3.copy(),
            BN=eye,
            omega_B=z3.copy(),
            wheel_speeds=np.zeros((n, n_wheels)),
            charge_J=np.zeros(n),
            battery_power_W=np.zeros(n),
            sun_N=np.tile([1.0, 0.0, 0.0], (n, 1)),
            sunlit=np.ones(n),
            B_N=z3.copy(),
            action=np.full(n, -1, dtype=np.int64),
            hold_BN=eye.copy(),
        )

    def copy(self) -> BatchState:
        return replace(self, **{k: np.array(v, copy=True) for k, v in vars(self).items()})


def sat_state(
    batch: BatchState,
    i: int,
    epoch: datetime,
    capacity_J: float,
    wheel_max_speed: np.ndarray,
    failure: str | None = None,
) -> SatState:
    """Copy ``i`` of a batch as a :class:`SatState` (``epoch`` is the mission epoch)."""
    BN = batch.BN[i].copy()
    return SatState(
        sim_time_s=float(batch.t_s[i]),
        epoch=epoch + timedelta(seconds=float(batch.start_offset_s[i])),
        r_BN_N=batch.r_N[i].copy(),
        v_BN_N=batch.v_N[i].copy(),
        sigma_BN=dcm_to_mrp(BN),
        omega_BN_B=batch.omega_B[i].copy(),
        wheel_speeds=batch.wheel_speeds[i].copy(),
        battery_charge_J=float(batch.charge_J[i]),
        battery_capacity_J=float(capacity_J),
        battery_power_W=float(batch.battery_power_W[i]),
        sun_B=BN @ batch.sun_N[i],
        eclipse=bool(batch.sunlit[i] < 0.5),
        shadow_factor=float(batch.sunlit[i]),
        B_B=BN @ batch.B_N[i],
        action=int(batch.action[i]),
        BN=BN,
        wheel_max_speed=np.asarray(wheel_max_speed, dtype=float).copy(),
        failure=failure,
    )
