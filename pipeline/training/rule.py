"""``train.algorithm: rule_based``: no training, the mission's rule written as the policy.

The rule is the twin's rule-based policy (``twin.baselines.RuleBasedPolicy``) with the
thresholds of ``train.warm_start.thresholds`` when a warm start is set (the teacher), else the
baseline's. Its policy is ``best/meta.json`` alone: the thresholds and what the rule reads
from the observation (:class:`schemas.bundle.RuleMeta`); the flight bundle runs it with
:mod:`flight_bundle.rule`. It is scored on the same held-out episodes as a trained checkpoint,
flown as the bundle flies it (from the observation, without the previous action's hysteresis).
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.progress import Progress
from pipeline.training.checkpoints import evaluation_row, flight_policy, policy_meta
from pipeline.training.evaluation import EnvFactory, evaluate, greedy
from schemas.errors import StageError
from schemas.mission import MissionConfig


def rule_meta(mission: MissionConfig) -> dict[str, Any]:
    """The policy meta of the mission's rule (``meta["rule"]`` holds it, ``meta["rule_arrays"]``
    the arrays it names).

    Raises:
        StageError: the observation lacks what the rule reads.
    """
    from twin.baselines import rule_based_policy

    ws = mission.train.warm_start
    rule = rule_based_policy(mission, **(ws.thresholds if ws is not None else {}))
    try:
        meta_rule, arrays = rule.rule_meta(mission.observation_spec)
    except ValueError as exc:
        raise StageError(f"train.algorithm rule_based: {exc}") from exc
    meta = policy_meta(mission, 0, 0)
    meta["network"] = None
    meta["rule"] = meta_rule.model_dump(mode="json")
    meta["rule_arrays"] = {k: np.asarray(v).tolist() for k, v in arrays.items()}
    return meta


def score_rule(
    mission: MissionConfig, meta: dict[str, Any], path: Path, env_factory: EnvFactory,
    progress: Progress,
) -> dict[str, Any]:
    """The rule's evaluation row on the held-out episodes (and its failures in ``meta``)."""
    started = time.time()
    ev = evaluate(
        greedy(flight_policy(None, mission, meta, path)),
        mission,
        mission.train.eval_episodes,
        env_factory=env_factory,
        duration_s=mission.train.eval_duration,
    )
    row = evaluation_row(0, "rule", 0, ev, time.time() - started)
    meta["evaluation"] = row
    meta["failures"] = ev.failures
    progress.log(
        f"train: rule_based: survived {ev.survived}/{ev.episodes}, mean return "
        f"{ev.mean_return:.2f}, actions {row['action_fractions']}"
    )
    return row
