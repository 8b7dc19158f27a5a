"""Survival against baselines: the agent, always-<action> and rule-based on the same episodes.

Every policy flies the same seeded episodes (copy ``e`` of every policy is seeded
``seed + e``), all in one batched twin (:class:`twin.core.TwinCore`), so the comparison is
paired: a policy that dies where another survives met exactly the same start, orbit and
disturbances. The agent flies its argmax action, as the flight bundle does.

Per policy: survival rate, mean time alive [s], failures by kind (``battery_depleted``,
``wheel_speed_limit``, ``altitude_low``: the twin's failure checks) and the share of its
decisions (alive) that chose each action.

The comparison runs once per *flight* (:func:`flights`): every engine of ``validate.engines``
(``native_fast``, ``native_high``, ``basilisk``) on the nominal mission, and with
``validate.randomised_twin`` the randomised twin (:data:`RANDOMISED`: native fast, each
episode drawing the mission's ``uncertainty:``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from pipeline.validation.sampling import ProbsFn
from schemas.uncertainty import nominal
from schemas.validate_settings import ENGINE_TWIN

if TYPE_CHECKING:
    from pipeline.progress import Progress
    from schemas.mission import MissionConfig
    from schemas.validate_settings import ValidateSettings
    from twin.core import TwinCore

#: The flight label of the randomised twin (native fast with the mission's uncertainty).
RANDOMISED = "randomised"

#: ``act(obs [n, d], core, index [n]) -> actions [n]``: one policy over its copies.
Actor = Callable[[np.ndarray, "TwinCore", np.ndarray], np.ndarray]


def agent_actor(probs_fn: ProbsFn) -> Actor:
    """The agent's argmax action (what the flight bundle recommends); a recurrent policy's
    own actor (its ``actor()``), which carries its state along each episode."""
    stateful = getattr(probs_fn, "actor", None)
    if callable(stateful):
        return stateful()

    def act(obs: np.ndarray, core: TwinCore, index: np.ndarray) -> np.ndarray:
        return np.argmax(np.asarray(probs_fn(obs)), axis=1)

    return act


def constant_actor(action: int) -> Actor:
    def act(obs: np.ndarray, core: TwinCore, index: np.ndarray) -> np.ndarray:
        return np.full(len(obs), action, dtype=np.int64)

    return act


def rule_based_actor(mission: MissionConfig) -> Actor:
    """The twin's rule-based baseline (:func:`twin.baselines.rule_based_policy`).

    It reads the true state of the copies (as an operator with full telemetry would), with
    hysteresis on the action each copy is holding.
    """
    from twin.baselines import rule_based_policy

    rule = rule_based_policy(mission)

    def act(obs: np.ndarray, core: TwinCore, index: np.ndarray) -> np.ndarray:
        return np.asarray(rule.act_batch(core.engine.state, core.plant), dtype=np.int64)[index]

    return act


def baseline_actors(mission: MissionConfig) -> dict[str, Actor]:
    """``always_<action>`` for every action, then ``rule_based``."""
    actors: dict[str, Actor] = {
        f"always_{name}": constant_actor(i) for i, name in enumerate(mission.action_spec.names)
    }
    actors["rule_based"] = rule_based_actor(mission)
    return actors


def fly(
    mission: MissionConfig,
    actors: dict[str, Actor],
    episodes: int,
    duration_s: float,
    seed: int,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Fly every actor on the same ``episodes`` seeded episodes; return the comparison.

    Returns:
        ``{"episodes", "duration_s", "seeds", "policies": {name: {"survival_rate",
        "mean_time_alive_s", "failures": {kind: count}, "action_shares": {action: share of
        live decisions}, "time_alive_s": [per episode]}}}``.
    """
    from twin.core import TwinCore
    from twin.state import FAILURES

    names = list(actors)
    n = len(names) * episodes
    core = TwinCore(mission, n, duration_s)
    seeds = [seed + e for e in range(episodes)]
    for p in range(len(names)):
        for e in range(episodes):
            core.seed(p * episodes + e, seeds[e])
    obs = core.reset(np.arange(n))
    alive = np.ones(n, dtype=bool)
    time_alive = np.full(n, float(duration_s))
    failure = np.zeros(n, dtype=np.int64)
    groups = [np.arange(p * episodes, (p + 1) * episodes) for p in range(len(names))]
    task = progress.task("validate: survival", core.max_steps) if progress is not None else None
    actions = np.zeros(n, dtype=np.int64)
    n_actions = len(mission.action_spec.names)
    chosen = np.zeros((len(names), n_actions), dtype=np.int64)
    for _ in range(core.max_steps):
        for p, (name, idx) in enumerate(zip(names, groups, strict=True)):
            live = idx[alive[idx]]
            if len(live):
                actions[live] = actors[name](obs[live], core, live)
                chosen[p] += np.bincount(actions[live], minlength=n_actions)[:n_actions]
        batch = core.step(actions)
        obs = batch.obs
        died = alive & batch.terminated
        if np.any(died):
            failure[died] = batch.outcome.failure[died]
            time_alive[died] = batch.outcome.failure_time_s[died]
        alive &= ~(batch.terminated | batch.truncated)
        if task is not None:
            task.advance()
        if not np.any(alive):
            break
    if task is not None:
        task.done()
    policies: dict[str, Any] = {}
    for p, (name, idx) in enumerate(zip(names, groups, strict=True)):
        kinds: dict[str, int] = {}
        for code in failure[idx]:
            if code:
                kinds[str(FAILURES[code])] = kinds.get(str(FAILURES[code]), 0) + 1
        policies[name] = {
            "survival_rate": float(np.mean(failure[idx] == 0)),
            "mean_time_alive_s": float(np.mean(time_alive[idx])),
            "failures": kinds,
            "action_shares": {
                a: float(chosen[p, j] / max(1, chosen[p].sum()))
                for j, a in enumerate(mission.action_spec.names)
            },
            "time_alive_s": time_alive[idx].tolist(),
        }
    return {"episodes": episodes, "duration_s": duration_s, "seeds": seeds, "policies": policies}


def has_uncertainty(mission: MissionConfig) -> bool:
    """Whether the mission's ``uncertainty:`` section draws anything."""
    return not mission.uncertainty.empty


def flight_mission(mission: MissionConfig, flight: str) -> MissionConfig:
    """The mission a flight flies: an engine of :data:`ENGINE_TWIN` on the nominal mission, or
    :data:`RANDOMISED` (native fast, the mission's uncertainty kept)."""
    if flight == RANDOMISED:
        update = ENGINE_TWIN["native_fast"]
    else:
        mission = nominal(mission)
        update = ENGINE_TWIN[flight]
    if any(getattr(mission.twin, k) != v for k, v in update.items()):
        mission = mission.model_copy(update={"twin": mission.twin.model_copy(update=update)})
    return mission


def flights(mission: MissionConfig, settings: ValidateSettings) -> list[str]:
    """The flights the validate stage flies, in order: the engines, then the randomised twin."""
    out = list(settings.engines)
    if settings.randomised_twin:
        out.append(RANDOMISED)
    return out


def flight_episodes(settings: ValidateSettings, flight: str, default_duration: float):
    """``(episodes, duration_s)`` of a flight (``validate.engine_survival`` overrides)."""
    per = settings.engine_survival.get(flight)
    episodes = (per.episodes if per is not None else None) or settings.survival_episodes
    duration = (per.duration if per is not None else None) or settings.survival_duration
    return episodes, float(duration or default_duration)


def survival_comparison(
    mission: MissionConfig,
    probs_fn: ProbsFn,
    settings: ValidateSettings,
    engine: str,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """The agent against every baseline on one flight's seeded episodes.

    ``engine`` is a flight (:func:`flights`): an engine name, or :data:`RANDOMISED`, which
    needs the mission's ``uncertainty:`` section (without one the result says ``skipped``).
    """
    if engine == RANDOMISED and not has_uncertainty(mission):
        return {"skipped": "the mission has no uncertainty: section (nothing to randomise)"}
    flown = flight_mission(mission, engine)
    episodes, duration = flight_episodes(settings, engine, float(flown.episode.duration))
    actors = {"agent": agent_actor(probs_fn), **baseline_actors(flown)}
    result = fly(flown, actors, episodes, duration, settings.seed + 10_000, progress)
    twin = flown.twin
    result["engine"] = {"engine": twin.engine, "fidelity": twin.fidelity,
                        "uncertainty": engine == RANDOMISED}
    return result
