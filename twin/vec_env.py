"""The batched vector env: ``n`` copies stepped in array operations, a stable-baselines3 VecEnv.

Copy ``i`` seeded with ``seed + i`` reproduces a single :class:`~twin.env.CubeSatEnv` reset with
``seed=seed + i``. Done copies reset automatically, with the last observation in
``info["terminal_observation"]``, as SB3's VecEnvs do.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices, VecEnvStepReturn

from schemas.mission import MissionConfig
from twin.core import TwinCore
from twin.state import SatState


class CubeSatVecEnv(VecEnv):
    """``n_envs`` copies of the twin of one mission (see :class:`twin.env.CubeSatEnv`)."""

    render_mode = None

    def __init__(self, mission: MissionConfig, n_envs: int, duration_s: float | None = None):
        self.mission = mission
        self.core = TwinCore(mission, n_envs, duration_s)
        d = mission.observation_spec.size
        obs_space = gym.spaces.Box(-np.inf, np.inf, (d,), np.float32)
        super().__init__(n_envs, obs_space, gym.spaces.Discrete(len(mission.actions)))
        self._actions = np.zeros(n_envs, dtype=np.int64)

    # SB3 VecEnv API -----------------------------------------------------------------------
    def reset(self) -> np.ndarray:
        for i, seed in enumerate(self._seeds):
            if seed is not None:
                self.core.seed(i, seed)
        self._reset_seeds()
        self._reset_options()
        obs = self.core.reset(np.arange(self.num_envs))
        self.reset_infos = [{"sim_time_s": 0.0} for _ in range(self.num_envs)]
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions, dtype=np.int64).reshape(self.num_envs)

    def step_wait(self) -> VecEnvStepReturn:
        core = self.core
        b = core.step(self._actions)
        done = b.terminated | b.truncated
        infos = core.infos(b)
        obs = b.obs
        if done.any():
            idx = np.flatnonzero(done)
            for i in idx:
                infos[i]["terminal_observation"] = obs[i].copy()
                infos[i]["TimeLimit.truncated"] = bool(b.truncated[i])
            obs = core.reset(idx)
        return obs, b.reward.astype(np.float32), done, infos

    def close(self) -> None:
        return None

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [getattr(self, attr_name, None) for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        setattr(self, attr_name, value)

    def env_method(
        self, method_name: str, *args: Any, indices: VecEnvIndices = None, **kwargs: Any
    ) -> list[Any]:
        return [getattr(self, method_name)(*args, **kwargs) for _ in self._indices(indices)]

    def env_is_wrapped(
        self, wrapper_class: type[gym.Wrapper], indices: VecEnvIndices = None
    ) -> list[bool]:
        return [False for _ in self._indices(indices)]

    def _indices(self, indices: VecEnvIndices) -> Iterable[int]:
        if indices is None:
            return range(self.num_envs)
        if isinstance(indices, int):
            return [indices]
        return indices

    # Twin API -----------------------------------------------------------------------------
    def get_state(self, i: int) -> SatState:
        """Copy ``i``'s current state (SI)."""
        return self.core.state(i)

    def set_state(self, i: int, state: SatState) -> None:
        """Overwrite copy ``i``'s state."""
        self.core.engine.set_state(i, state)
