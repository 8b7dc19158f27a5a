"""Scoring a policy on seeded, held-out twin episodes (batched): survival first, then return.

The train stage scores every checkpoint with it, the twin stage scores the baselines with it on
the same seeds, so their numbers compare directly.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from schemas.mission import MissionConfig

if TYPE_CHECKING:
    from stable_baselines3.common.vec_env import VecEnv

#: Held-out evaluation seeds start here (training envs use the train seed and its successors).
EVAL_SEED = 1_000_003


class EnvFactory(Protocol):
    """Builds ``n_envs`` batched episodes of ``mission`` (the twin's vector env, or a test's)."""

    def __call__(
        self, mission: MissionConfig, n_envs: int, seed: int | None, duration_s: float | None
    ) -> VecEnv: ...


def twin_vec_env(
    mission: MissionConfig, n_envs: int, seed: int | None, duration_s: float | None
) -> VecEnv:
    """The twin's batched vector env (imported lazily)."""
    from twin import make_vec_env

    return make_vec_env(mission, n_envs, seed=seed, duration_s=duration_s)


@dataclass(frozen=True)
class Evaluation:
    """One policy's numbers on held-out episodes.

    Attributes:
        episodes: Episodes run.
        survived: Episodes that reached the time limit without a failure.
        mean_return: Mean undiscounted return.
        std_return: Standard deviation of the return.
        mean_survival_s: [s] Mean time until failure or the end.
        action_fractions: Fraction of decisions per action name.
        failures: Failure name -> count.
    """

    episodes: int
    survived: int
    mean_return: float
    std_return: float
    mean_survival_s: float
    action_fractions: dict[str, float]
    failures: dict[str, int]

    @property
    def survival_rate(self) -> float:
        return self.survived / self.episodes

    def rank(self) -> tuple[float, float]:
        """Sort key: survival rate first, then mean return."""
        return (self.survival_rate, self.mean_return)


def evaluate(
    act: Callable[[np.ndarray], np.ndarray],
    mission: MissionConfig,
    episodes: int,
    seed: int = EVAL_SEED,
    env_factory: EnvFactory = twin_vec_env,
    duration_s: float | None = None,
) -> Evaluation:
    """Run ``episodes`` seeded episodes in one batched env and score a policy.

    Args:
        act: Maps observations ``[N, obs_dim]`` to action indices ``[N]``.
        mission: The mission (full-length episodes unless ``duration_s``).
        episodes: Number of episodes (one per batched env; each counts its first episode).
        seed: Seed of the first env (the others follow).
        env_factory: ``(mission, n_envs, seed, duration_s) -> VecEnv``.
        duration_s: [s] Episode length (default: the mission's).
    """
    env = env_factory(mission, episodes, seed, duration_s)
    try:
        names = mission.action_spec.names
        dt = mission.episode.decision_interval
        obs = env.reset()
        active = np.ones(episodes, dtype=bool)
        returns = np.zeros(episodes)
        steps = np.zeros(episodes)
        survived = np.zeros(episodes, dtype=bool)
        counts = np.zeros(len(names))
        failures: dict[str, int] = {}
        while active.any():
            action = np.asarray(act(obs), dtype=np.int64).reshape(-1)
            counts += np.bincount(action[active], minlength=len(names))
            obs, reward, done, infos = env.step(action)
            returns[active] += reward[active]
            steps[active] += 1
            for i in np.flatnonzero(done & active):
                failure = infos[i].get("failure")
                survived[i] = not failure
                if failure:
                    failures[str(failure)] = failures.get(str(failure), 0) + 1
                active[i] = False
    finally:
        env.close()
    return Evaluation(
        episodes=episodes,
        survived=int(survived.sum()),
        mean_return=float(returns.mean()),
        std_return=float(returns.std()),
        mean_survival_s=float(steps.mean() * dt),
        action_fractions={n: float(c / max(counts.sum(), 1)) for n, c in zip(names, counts, strict=True)},
        failures=failures,
    )


def greedy(policy: Any) -> Callable[[np.ndarray], np.ndarray]:
    """The deterministic (argmax) policy of anything with ``probs(obs)`` (a numpy actor, the
    flight bundle's policy)."""
    return lambda obs: policy.probs(obs).argmax(axis=-1)


