"""Background states: the inputs a grid does not set, drawn from nominal twin rollouts.

``background_episodes`` copies of the twin fly the rule-based policy (nominal operations) for
``background_duration`` each, seeded ``seed + e``; every ``background_every``-th decision step of
a live copy is kept, with its eclipse flag. States after a failure are never kept.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from pipeline.validation.sampling import Backgrounds
from pipeline.validation.survival import Actor, rule_based_actor
from schemas.errors import StageError

if TYPE_CHECKING:
    from pipeline.progress import Progress
    from schemas.mission import MissionConfig
    from schemas.validate_settings import ValidateSettings


def collect_backgrounds(
    mission: MissionConfig,
    settings: ValidateSettings,
    progress: Progress | None = None,
    actor: Actor | None = None,
) -> Backgrounds:
    """Roll the twin out under the rule-based policy and keep thinned states.

    Raises:
        StageError: no state survived to be kept.
    """
    from twin.core import TwinCore

    n = settings.background_episodes
    core = TwinCore(mission, n, float(settings.background_duration))
    for e in range(n):
        core.seed(e, settings.seed + e)
    act = actor if actor is not None else rule_based_actor(mission)
    obs = core.reset(np.arange(n))
    alive = np.ones(n, dtype=bool)
    kept_obs, kept_eclipse = [], []
    eclipse = np.asarray(core.engine.state.sunlit < 0.5, dtype=bool)
    task = progress.task("validate: backgrounds", core.max_steps) if progress is not None else None
    every = settings.background_every
    for step in range(core.max_steps):
        if step % every == 0 and np.any(alive):
            kept_obs.append(obs[alive].astype(np.float64))
            kept_eclipse.append(eclipse[alive])
        idx = np.flatnonzero(alive)
        actions = np.zeros(n, dtype=np.int64)
        actions[idx] = act(obs[idx], core, idx)
        batch = core.step(actions)
        obs, eclipse = batch.obs, np.asarray(batch.eclipse, dtype=bool)
        alive &= ~(batch.terminated | batch.truncated)
        if task is not None:
            task.advance()
        if not np.any(alive):
            break
    if task is not None:
        task.done()
    if not kept_obs:
        raise StageError(
            f"validate: no background state survived {n} rule-based rollouts; "
            "hint: check the mission's twin (the rule-based policy fails at once)"
        )
    return Backgrounds(obs=np.concatenate(kept_obs), eclipse=np.concatenate(kept_eclipse))
