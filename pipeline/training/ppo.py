"""PPO wiring (stable-baselines3): the learner's vector env, a new model, a resumed model.

Imports SB3 and torch at module level: the train stage imports this module only when it runs.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import torch.nn as nn
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecEnv, VecEnvWrapper, VecMonitor

from pipeline.training.evaluation import EnvFactory
from schemas.mission import MissionConfig
from schemas.train_settings import TrainSettings


def learning_rate_schedule(rate: float, schedule: str) -> float | Callable[[float], float]:
    """SB3's learning rate: a float, or a function of the progress remaining (1 -> 0).

    SB3 computes the progress from the total timesteps of the whole run, also on resume
    (``reset_num_timesteps=False``), so a resumed run continues the same line.
    """
    if schedule == "constant":
        return rate

    def linear(progress_remaining: float) -> float:
        return rate * (0.1 + 0.9 * progress_remaining)

    return linear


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


def learner_env(
    env_factory: EnvFactory, mission: MissionConfig, n: int, seed: int, duration_s: float
) -> ScaleReward:
    """The learner's vector env: monitored (raw returns), rewards scaled by ``train.reward_scale``
    (default: the number of decisions in an episode of ``duration_s``)."""
    vec = VecMonitor(env_factory(mission, n, seed, duration_s))
    scale = mission.train.reward_scale
    if scale is None:
        scale = duration_s / mission.episode.decision_interval
    return ScaleReward(vec, float(scale))


def new_model(settings: TrainSettings, vec: VecEnv, seed: int, tensorboard: str | None) -> PPO:
    """A fresh PPO learner with the mission's hyperparameters."""
    t = settings
    batch = min(t.batch_size, t.n_envs * t.n_steps)
    return PPO(
        "MlpPolicy",
        vec,
        learning_rate=learning_rate_schedule(t.learning_rate, t.lr_schedule),
        n_steps=t.n_steps,
        batch_size=batch,
        n_epochs=t.n_epochs,
        gamma=t.gamma,
        gae_lambda=t.gae_lambda,
        ent_coef=t.ent_coef,
        clip_range=t.clip_range,
        policy_kwargs={
            "net_arch": {"pi": list(t.net_arch), "vf": list(t.net_arch)},
            "activation_fn": nn.Tanh if t.activation == "tanh" else nn.ReLU,
        },
        seed=seed,
        device="cpu",
        verbose=0,
        tensorboard_log=tensorboard,
    )


def resumed_model(
    zip_path: Path, vec: VecEnv, seed: int, timesteps: int, tensorboard: str | None
) -> PPO:
    """A learner loaded from a checkpoint, its random streams reseeded from where it stopped."""
    model = PPO.load(zip_path, env=vec, device="cpu", tensorboard_log=tensorboard)
    model.set_random_seed(seed + timesteps)
    return model
