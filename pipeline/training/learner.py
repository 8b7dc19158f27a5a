"""The learner's wiring: its vector env (raw returns monitored, rewards scaled, action masks),
a new model and a resumed one of ``train.algorithm`` (see :mod:`pipeline.training.algorithms`).

Imports SB3 at module level: the train stage imports this module only when it runs.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper, VecMonitor

from pipeline.training.algorithms import algorithm
from pipeline.training.evaluation import EnvFactory
from schemas.actions import action_masks
from schemas.bundle import Masker
from schemas.mission import MissionConfig
from schemas.train_settings import TrainSettings


class ScaleReward(VecEnvWrapper):
    """Multiplies rewards for the learner; VecMonitor inside keeps raw returns."""

    def __init__(self, venv: VecEnv, scale: float):
        super().__init__(venv)
        self.scale = scale

    def reset(self):
        return self.venv.reset()

    def step_wait(self):
        obs, reward, done, infos = self.venv.step_wait()
        return obs, reward * self.scale, done, infos


class ActionMasks(VecEnvWrapper):
    """Exposes ``action_masks()`` (sb3-contrib's protocol) from the last observations, with the
    mission's ``requires`` evaluated as the flight bundle does (:class:`schemas.bundle.Masker`).
    """

    def __init__(self, venv: VecEnv, masker: Masker):
        super().__init__(venv)
        self.masker = masker
        self._obs = None

    def reset(self):
        self._obs = self.venv.reset()
        return self._obs

    def step_wait(self):
        obs, reward, done, infos = self.venv.step_wait()
        self._obs = obs  # after a done, the next episode's first observation
        return obs, reward, done, infos

    def action_masks(self) -> np.ndarray:
        """``[n_envs, n_actions]`` bool: the actions allowed now."""
        return self.masker.allowed(self._obs)

    def has_attr(self, attr_name: str) -> bool:
        return attr_name == "action_masks" or self.venv.has_attr(attr_name)

    def env_method(self, method_name: str, *args: Any, indices: Any = None, **kwargs: Any):
        if method_name != "action_masks":
            return self.venv.env_method(method_name, *args, indices=indices, **kwargs)
        rows = self.action_masks()
        if indices is None:
            return list(rows)
        return [rows[i] for i in ([indices] if isinstance(indices, int) else indices)]


def learner_env(
    env_factory: EnvFactory, mission: MissionConfig, n: int, seed: int, duration_s: float
) -> ScaleReward:
    """The learner's vector env: monitored (raw returns), rewards scaled by ``train.reward_scale``
    (default: the number of decisions in an episode of ``duration_s``), and for a masked
    algorithm the action masks of the mission's ``requires``."""
    vec = env_factory(mission, n, seed, duration_s)
    if algorithm(mission.train.algorithm).masked:
        masks = action_masks(mission.actions, mission.observation_spec)
        vec = ActionMasks(vec, Masker(masks, mission.observation_spec.names,
                                      mission.action_spec.names))
    vec = VecMonitor(vec)
    scale = mission.train.reward_scale
    if scale is None:
        scale = duration_s / mission.episode.decision_interval
    return ScaleReward(vec, float(scale))


def new_model(settings: TrainSettings, vec: VecEnv, seed: int, tensorboard: str | None) -> Any:
    """A fresh learner of ``train.algorithm`` with the mission's hyperparameters."""
    return algorithm(settings.algorithm).new(settings, vec, seed, tensorboard)


def resumed_model(
    settings: TrainSettings, zip_path: Path, vec: VecEnv, seed: int, timesteps: int,
    tensorboard: str | None,
) -> Any:
    """A learner loaded from a checkpoint, its random streams reseeded from where it stopped."""
    model = algorithm(settings.algorithm).load(zip_path, vec, tensorboard)
    model.set_random_seed(seed + timesteps)
    return model
