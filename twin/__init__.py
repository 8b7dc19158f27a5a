"""The digital twin: physics, macro-action flight software, and Gymnasium envs.

Public API: :func:`make_env`, :func:`make_vec_env`; states are :class:`twin.state.SatState`;
observations come from :func:`twin.observation.observe`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from schemas.mission import MissionConfig
    from twin.env import CubeSatEnv
    from twin.vec_env import CubeSatVecEnv


def make_env(
    mission: MissionConfig, seed: int | None = None, duration_s: float | None = None
) -> CubeSatEnv:
    """The twin of ``mission`` as a Gymnasium env (engine chosen by ``mission.twin.engine``).

    Args:
        mission: The validated mission.
        seed: Seed of the first ``reset()`` (later resets continue the generator).
        duration_s: [s] Episode length; overrides ``mission.episode.duration`` (training uses
            10-day episodes starting at random times within it).
    """
    from twin.env import CubeSatEnv

    env = CubeSatEnv(mission, duration_s=duration_s)
    if seed is not None:
        env.reset(seed=seed)
    return env


def make_vec_env(
    mission: MissionConfig, n_envs: int, seed: int | None = None, duration_s: float | None = None
) -> CubeSatVecEnv:
    """``n_envs`` copies of the twin as a batched stable-baselines3 ``VecEnv``.

    Copy ``i`` uses seed ``seed + i`` (applied at the next ``reset()``).
    """
    from twin.vec_env import CubeSatVecEnv

    venv = CubeSatVecEnv(mission, n_envs, duration_s=duration_s)
    if seed is not None:
        venv.seed(seed)
    return venv


__all__ = ["make_env", "make_vec_env"]
