"""Hand-written policies and synthetic backgrounds for the validation tests.

Each policy is a plain ``probs(obs[N, d]) -> [N, 3]`` function over lime's normalised
observation (actions drift, charge, desaturate). In the synthetic backgrounds a state is in
eclipse when ``r_BN_N[0] < 0``, so an eclipse-keyed policy can read it from the observation.
"""

from __future__ import annotations

import numpy as np

from pipeline.validation.sampling import Backgrounds


def _softmax(z: np.ndarray) -> np.ndarray:
    z = z - z.max(axis=1, keepdims=True)
    e = np.exp(z)
    return e / e.sum(axis=1, keepdims=True)


class Reader:
    """Reads operator values out of lime's normalised observation by component name."""

    def __init__(self, spec):
        self.battery = spec.index("battery_charge_fraction")
        sl = spec.feature_slice("wheel_speed_fraction")
        self.wheels = np.arange(sl.start, sl.stop)
        self.r_x = spec.index("r_BN_N[0]")
        self.scales = np.array([c.scale for c in spec.components])

    def battery_fraction(self, obs):
        return obs[:, self.battery] * self.scales[self.battery]

    def saturation(self, obs):
        return np.abs(obs[:, self.wheels] * self.scales[self.wheels]).max(axis=1)

    def sunlit(self, obs):
        return obs[:, self.r_x] >= 0


def good_policy(spec):
    """Drift when healthy, charge when the battery is low, desaturate when the wheels are high."""
    r = Reader(spec)

    def probs(obs):
        obs = np.asarray(obs, dtype=np.float64)
        b, w = r.battery_fraction(obs), r.saturation(obs)
        z = np.stack([np.zeros(len(obs)), 12.0 * (0.3 - b), 12.0 * (w - 0.7)], axis=1)
        return _softmax(z)

    return probs


def constant_policy(index: int, n_actions: int = 3):
    def probs(obs):
        out = np.zeros((len(obs), n_actions))
        out[:, index] = 1.0
        return out

    return probs


def battery_only_policy(spec):
    """Reads the battery alone: charge when low, else drift (blind to the wheels)."""
    r = Reader(spec)

    def probs(obs):
        b = r.battery_fraction(np.asarray(obs, dtype=np.float64))
        z = np.stack([np.zeros(len(b)), 12.0 * (0.3 - b), np.full(len(b), -5.0)], axis=1)
        return _softmax(z)

    return probs


def wheels_only_policy(spec):
    """Reads the wheels alone: desaturate when high, else drift (blind to the battery)."""
    r = Reader(spec)

    def probs(obs):
        w = r.saturation(np.asarray(obs, dtype=np.float64))
        z = np.stack([np.zeros(len(w)), np.full(len(w), -5.0), 12.0 * (w - 0.7)], axis=1)
        return _softmax(z)

    return probs


def eclipse_policy(spec):
    """Keys on the eclipse alone: charge whenever sunlit, drift in eclipse."""
    r = Reader(spec)

    def probs(obs):
        sun = r.sunlit(np.asarray(obs, dtype=np.float64))
        z = np.stack([np.zeros(len(sun)), np.where(sun, 5.0, -5.0), np.full(len(sun), -5.0)], 1)
        return _softmax(z)

    return probs


def synthetic_backgrounds(spec, n: int = 256, seed: int = 0) -> Backgrounds:
    """Plausible normalised states: random attitude and rates, a circular orbit, mid battery."""
    rng = np.random.default_rng(seed)
    obs = rng.normal(0.0, 0.3, size=(n, spec.size))
    r = Reader(spec)
    obs[:, r.battery] = rng.uniform(0.4, 0.9, n) / r.scales[r.battery]
    obs[:, r.wheels] = rng.uniform(-0.3, 0.3, (n, len(r.wheels))) / r.scales[r.wheels]
    eclipse = obs[:, r.r_x] < 0
    return Backgrounds(obs=obs, eclipse=eclipse)
