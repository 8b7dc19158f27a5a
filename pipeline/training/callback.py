"""The SB3 callback of a training run: per-update metrics, checkpoints, the warm start's freeze.

Imports SB3 at module level (its base class): the train stage imports this module only when it
runs.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback

from pipeline.progress import Progress, TaskHandle
from pipeline.training.checkpoints import save_checkpoint
from pipeline.training.evaluation import EnvFactory
from pipeline.training.warm_start import actor_parameters
from schemas.mission import MissionConfig

#: Metrics columns and the SB3 logger keys (``train/<key>``) they are read from.
LOGGED = (
    ("entropy_loss", "entropy_loss"),
    ("policy_loss", "policy_gradient_loss"),
    ("value_loss", "value_loss"),
    ("approx_kl", "approx_kl"),
    ("clip_fraction", "clip_fraction"),
    ("explained_variance", "explained_variance"),
)


class TrainingCallback(BaseCallback):
    """Records a metrics row per PPO update and checkpoints every ``every_updates`` updates.

    Args:
        mission: The mission (held-out evaluation flies it).
        seed: The training seed.
        seed_dir: Where the seed's checkpoints go.
        every_updates: Checkpoint cadence in PPO updates.
        metrics: The metrics rows so far (appended to in place; a resumed run passes its own).
        evals: The evaluation rows so far (appended to in place).
        env_factory: Builds the held-out evaluation's vector env.
        progress: Where checkpoint notes go.
    """

    def __init__(
        self,
        mission: MissionConfig,
        seed: int,
        seed_dir: Path,
        every_updates: int,
        metrics: list[dict],
        evals: list[dict],
        env_factory: EnvFactory,
        progress: Progress,
    ):
        super().__init__(verbose=0)
        self.mission = mission
        self.seed = seed
        self.seed_dir = seed_dir
        self.every = every_updates
        self.metrics = metrics
        self.evals = evals
        self.env_factory = env_factory
        self.progress = progress
        #: The progress bar of this seed (set before learning starts).
        self.bar: TaskHandle | None = None
        self.t0 = time.time()
        self.last_t = 0.0
        self.last_steps = 0
        self.updates = len(metrics)
        self.ended = 0
        self.failed = 0
        #: The actor stays frozen while the timesteps are at most this (warm start).
        self.frozen_until = 0

    def _on_training_start(self) -> None:
        self.last_t = time.time()
        self.last_steps = self.model.num_timesteps

    def _on_step(self) -> bool:
        dones = self.locals["dones"]
        if dones.any():
            for i in np.flatnonzero(dones):
                self.ended += 1
                if self.locals["infos"][i].get("failure"):
                    self.failed += 1
        return True

    def _on_rollout_end(self) -> None:
        model = self.model
        now = time.time()
        steps = model.num_timesteps
        if self.frozen_until:
            # Called before the update on this rollout: freeze or free the actor for it.
            for p in actor_parameters(model.policy):
                p.requires_grad_(steps > self.frozen_until)
        rate = (steps - self.last_steps) / max(now - self.last_t, 1e-9)
        self.last_t, self.last_steps = now, steps
        self.updates += 1
        buf = list(model.ep_info_buffer)
        logged = model.logger.name_to_value
        row = {
            "seed": self.seed,
            "update": self.updates,
            "timesteps": steps,
            "wall_s": round(now - self.t0, 2),
            "env_steps_per_s": round(rate, 1),
            "ep_return_mean": round(float(np.mean([e["r"] for e in buf])), 4) if buf else "",
            "ep_len_mean": round(float(np.mean([e["l"] for e in buf])), 1) if buf else "",
            "episodes": self.ended,
            "train_survival": round(1 - self.failed / self.ended, 4) if self.ended else "",
        }
        for key, logged_as in LOGGED:
            value = logged.get(f"train/{logged_as}")
            row[key] = round(float(value), 6) if value is not None else ""
        self.metrics.append(row)
        self.ended = self.failed = 0
        if self.bar is not None:
            self.bar.update(steps)
        if self.updates % self.every == 0:
            self.checkpoint(model)

    def checkpoint(self, model: PPO) -> None:
        """Save and score a checkpoint of ``model`` now (see :func:`save_checkpoint`)."""
        row = save_checkpoint(
            model, self.mission, self.seed, self.seed_dir, self.metrics, self.env_factory,
            self.progress,
        )
        self.evals.append(row)
