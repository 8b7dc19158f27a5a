"""A tiny battery-and-wheel toy with the twin's vector-env interface, for the train-stage tests.

It is not the twin: it only exercises the training machinery (checkpoints, evaluation, best
choice, resume) in a fraction of a second per update. Its observation has the mission's
observation spec (so a policy trained on it loads like a real one); only the battery and wheel
components carry state, the others are zero. Drift drains the battery and spins the wheels up,
charge refills the battery, desaturate spins the wheels down and costs charge; an empty battery
or a saturated wheel is a failure (``info["failure"]``).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np


class ToyEnv(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, mission, duration_s=None):
        spec = mission.observation_spec
        self.i_batt = spec.index("battery_charge_fraction")
        self.wheels = spec.feature_slice("wheel_speed_fraction")
        self.n_obs = spec.size
        self.observation_space = gym.spaces.Box(-10.0, 10.0, (self.n_obs,), np.float32)
        self.action_space = gym.spaces.Discrete(len(mission.actions))
        self.kinds = [a.kind for a in mission.actions]
        dt = mission.episode.decision_interval
        self.max_steps = int(round((duration_s or mission.episode.duration) / dt))

    def _obs(self):
        obs = np.zeros(self.n_obs, dtype=np.float32)
        obs[self.i_batt] = self.batt
        obs[self.wheels] = self.wheel
        return obs

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.batt = float(self.np_random.uniform(0.4, 0.9))
        n = self.wheels.stop - self.wheels.start
        self.wheel = self.np_random.uniform(-0.3, 0.3, n).astype(np.float32)
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        kind = self.kinds[int(action)]
        drift = self.np_random.normal(0.01, 0.005, self.wheel.shape).astype(np.float32)
        if kind == "charge":
            self.batt = min(1.0, self.batt + 0.03)
            self.wheel += drift
        elif kind == "desaturate":
            self.batt -= 0.01
            self.wheel *= 0.7
        else:
            self.batt -= 0.01
            self.wheel += drift
        self.t += 1
        failure = None
        if self.batt <= 0.0:
            failure = "battery_empty"
        elif np.abs(self.wheel).max() >= 1.0:
            failure = "wheel_saturated"
        terminated = failure is not None
        truncated = not terminated and self.t >= self.max_steps
        reward = (-2.0 if terminated else 1.0 / self.max_steps) + (0.002 if kind == "drift" else 0)
        info = {"failure": failure} if failure else {}
        return self._obs(), float(reward), terminated, truncated, info


def toy_vec_env(mission, n_envs, seed=None, duration_s=None):
    """The twin's ``make_vec_env`` signature, built on SB3's DummyVecEnv."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    vec = DummyVecEnv([lambda: ToyEnv(mission, duration_s) for _ in range(n_envs)])
    vec.seed(seed)
    return vec
