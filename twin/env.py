"""The single Gymnasium env of the twin (one spacecraft, the same engine as the vector env)."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from schemas.actions import action_masks
from schemas.bundle import Masker
from schemas.mission import MissionConfig
from twin.core import TwinCore
from twin.state import SatState


class CubeSatEnv(gym.Env):
    """One CubeSat of a mission file, choosing macro actions.

    ## Observation

    ``Box(-inf, inf, (d,), float32)`` in ``mission.observation_spec`` order; each component is
    the raw SI value divided by its fixed ``scale``. Default (the LIME paper's Table 1):

    | component | unit | default scale |
    |---|---|---|
    | ``sigma_BN[0..2]`` | - | 1 |
    | ``omega_BN_B[0..2]`` | rad/s | 0.01 (lime: 0.5 deg/s) |
    | ``r_BN_N[0..2]`` | m | 7e6 |
    | ``v_BN_N[0..2]`` | m/s | 8e3 |
    | ``battery_charge_fraction`` | - | 1 |
    | ``wheel_speed_fraction[i]`` | - | 1 |

    Optional features: ``BN`` (9), ``sun_B`` (3), ``eclipse`` (1: in shadow), ``orbit_phase``
    (cos and sin of the argument of latitude).

    ## Actions

    ``Discrete(len(mission.actions))``: action ``i`` is ``mission.actions[i]`` (kinds drift,
    charge, desaturate, payload), held for ``episode.decision_interval``. ``action_masks()``
    says which actions' ``requires`` preconditions hold on the last observation.

    ## Rewards

    The mission's weighted terms (:mod:`twin.reward`): survival (the fraction of the episode
    survived, about 1 for a full episode), failure (once), mode_time, battery_low, wheel_high,
    intervention, magnetorquer_energy, action_change. ``info`` carries each weighted term as
    ``reward/<kind>[:<action>]``.

    ## Termination and truncation

    ``terminated`` when a failure check fires inside the step: ``battery_depleted``,
    ``wheel_speed_limit`` (any wheel at its limit) or ``altitude_low``; ``info["failure"]``
    names it. ``truncated`` at the episode duration (six months by default, or ``duration_s``).
    Every ``info`` has ``sim_time_s``, ``failure``, ``eclipse``, ``battery_charge_fraction``,
    ``max_wheel_speed_fraction``, ``action`` and the reward terms.

    ## State

    ``env.unwrapped.state`` is a :class:`twin.state.SatState` (SI values).

    ## Version history

    - v0: native engine, fast (slew at rate then hold) and high (MRP feedback at 1 s)
      fidelities.
    - v0, compiled: the fast fidelity runs through numba (``twin.engines.fast_kernel``) when installed;
      same equations, rollouts equal to rounding (which chaotic lime rollouts amplify), and
      vector-env copies equal single envs bit for bit.
    """

    metadata = {"render_modes": []}
    render_mode = None

    def __init__(self, mission: MissionConfig, duration_s: float | None = None):
        self.mission = mission
        self.core = TwinCore(mission, 1, duration_s)
        d = mission.observation_spec.size
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (d,), np.float32)
        self.action_space = gym.spaces.Discrete(len(mission.actions))
        self._needs_reset = True
        masks = action_masks(mission.actions, mission.observation_spec)
        self._masker = Masker(masks, mission.observation_spec.names, mission.action_spec.names)
        self._obs = np.zeros(d, dtype=np.float32)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self.core.rngs[0] = self.np_random
        obs = self.core.reset(np.array([0]))
        self._needs_reset = False
        s = self.core.engine.state
        info = {
            "sim_time_s": 0.0,
            "failure": None,
            "eclipse": bool(s.sunlit[0] < 0.5),
            "battery_charge_fraction": float(s.charge_J[0] / self.core.plant.capacity_J),
            "max_wheel_speed_fraction": float(
                np.max(np.abs(s.wheel_speeds[0]) / self.core.plant.wheel_max_speed)
            ),
        }
        self._obs = obs[0]
        return obs[0], info

    def step(self, action: int | np.integer) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        if self._needs_reset:
            raise RuntimeError("CubeSatEnv.step: call reset() first (the episode has ended)")
        b = self.core.step(np.array([int(action)]))
        terminated, truncated = bool(b.terminated[0]), bool(b.truncated[0])
        self._needs_reset = terminated or truncated
        self._obs = b.obs[0]
        return b.obs[0], float(b.reward[0]), terminated, truncated, self.core.info(b, 0)

    def action_masks(self) -> np.ndarray:
        """``(n_actions,)`` bool: the actions whose ``requires`` hold on the last observation
        (sb3-contrib's MaskablePPO protocol; the flight bundle masks the same way)."""
        return self._masker.allowed(self._obs)

    @property
    def state(self) -> SatState:
        """The current state (SI)."""
        return self.core.state(0)

    def set_state(self, state: SatState) -> np.ndarray:
        """Overwrite the state (e.g. from a reference scenario); returns the observation."""
        self.core.engine.set_state(0, state)
        self._obs = self.core.observer(self.core.engine.state)[0]
        return self._obs
