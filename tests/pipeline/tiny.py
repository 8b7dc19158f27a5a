"""Tiny budgets the training tests share: seconds per run on the real twin or the toy env."""

from __future__ import annotations

TINY_TRAIN = [
    "train.n_envs=4",
    "train.n_steps=64",
    "train.batch_size=256",
    "train.n_epochs=1",
    "train.checkpoint_every_episodes=1",
    'train.episode_duration="1 day"',
    'episode.duration="1 day"',
]
"""PPO on 4 envs x 64 steps, one checkpoint per one-day episode."""

SMALL_WARM_START = [
    "train.warm_start.states=2048",
    "train.warm_start.epochs=2",
    "train.warm_start.critic_updates=1",
]
"""lime's warm start cut to a couple of seconds (the teacher flies the real twin)."""

SHORT_DOWNLINK_TRAINING = ['downlink.train_time="7 day"']
"""The bundle stage's prefix codes trained on a week of twin."""


class NoTwin:
    """Stands in for the twin stage where a test trains on its own env."""

    name = "twin"
    needs = ()

    def config_key(self, mission):
        return "none"

    def run(self, ctx):
        return {}
