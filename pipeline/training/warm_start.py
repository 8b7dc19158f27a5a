"""Behaviour cloning of a teacher policy before PPO (``train.warm_start``, "kickstarting").

The teacher (the twin's rule-based policy, with the mission's thresholds) flies the learner's
own training episodes (``train.starts``) in a batched twin; each state is labelled with the
teacher's choice, while a share ``explore`` of the steps takes a random action so that the
states an imperfect student drifts into are labelled too. A share ``start_share`` of the states
are fresh starts themselves (resets, labelled as drawn): the corners only the starts reach
(``train.starts.wheels_together``: every wheel high, in eclipse too) are left within a few
decisions by a rollout, so without them they would weigh nothing in the fit. The actor of
the SB3 policy is then fitted to the labels by cross-entropy; the critic is left for PPO, which
runs its first ``critic_updates`` updates with the actor frozen (see
:mod:`pipeline.training.callback`).

With the environment variable :data:`CACHE_ENV` naming a directory (``pipeline tune`` sets it
to ``<tune dir>/clones``), a clone is kept there by its inputs (:func:`clone_inputs`) and a
later run with the same inputs loads it instead of cloning again.
"""

from __future__ import annotations

import json
import os
import shutil
import time
import uuid
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from pipeline.progress import Progress
from pipeline.training.cloning import clone_epochs
from pipeline.training.starts import training_mission
from schemas.mission import MissionConfig

if TYPE_CHECKING:
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.policies import ActorCriticPolicy

#: Share of the states held out to measure how well the student agrees with the teacher.
HELD_OUT = 0.1
#: Environment variable naming a directory of clones kept by their inputs (unset: none kept).
CACHE_ENV = "PIPELINE_WARM_START_CACHE"
#: Training settings the clone does not depend on (the learner's own, read after it).
_NOT_CLONE_INPUTS = (
    "timesteps", "n_steps", "batch_size", "n_epochs", "learning_rate", "lr_schedule", "gamma",
    "gae_lambda", "ent_coef", "clip_range", "seeds", "checkpoint_every_episodes",
    "eval_episodes", "eval_duration", "reward_scale", "tensorboard", "dqn",
)


def actor_parameters(policy: ActorCriticPolicy) -> list[torch.nn.Parameter]:
    """The parameters of an SB3 actor-critic policy's actor (the policy net and its head, and
    a recurrent policy's actor LSTM)."""
    lstm = getattr(policy, "lstm_actor", None)
    return [*(lstm.parameters() if lstm is not None else ()),
            *policy.mlp_extractor.policy_net.parameters(), *policy.action_net.parameters()]


def teacher_states(
    mission: MissionConfig, seed: int, progress: Progress | None = None
) -> tuple[np.ndarray, np.ndarray, dict[str, float]]:
    """Observations and the teacher's actions on the learner's episodes, and the teacher's
    action shares. ``mission`` is the training mission (its starts are the learner's)."""
    from twin.baselines import rule_based_policy
    from twin.core import TwinCore

    t = mission.train
    ws = t.warm_start
    teacher = rule_based_policy(mission, **ws.thresholds)
    n = t.n_envs
    n_starts = round(ws.states * ws.start_share)
    steps = max(1, -(-(ws.states - n_starts) // n))
    core = TwinCore(mission, n, t.episode_duration)
    for i in range(n):
        core.seed(i, 7_000_000 + seed * n + i)  # away from training (seed + i) and evaluation
    obs = core.reset(np.arange(n))
    rng = np.random.default_rng(seed)
    n_actions = len(mission.actions)
    xs = np.empty((steps * n, obs.shape[1]), dtype=np.float32)
    ys = np.empty(steps * n, dtype=np.int64)
    bar = progress.task("warm start: teacher states", total=steps) if progress else None
    for k in range(steps):
        label = teacher.act_batch(core.engine.state, core.plant)
        act = np.where(rng.random(n) < ws.explore, rng.integers(0, n_actions, n), label)
        xs[k * n:(k + 1) * n], ys[k * n:(k + 1) * n] = obs, label
        b = core.step(act)
        obs = b.obs
        done = b.terminated | b.truncated
        if done.any():
            obs = core.reset(np.flatnonzero(done))
        if bar is not None and (k % 50 == 0 or k == steps - 1):
            bar.update(k + 1)
    if bar is not None:
        bar.done()
    xs, ys = xs[: ws.states - n_starts], ys[: ws.states - n_starts]
    if n_starts:
        sx, sy = start_states(core, teacher, n_starts)
        xs, ys = np.concatenate([xs, sx]), np.concatenate([ys, sy])
    names = [a.name for a in mission.actions]
    shares = {name: round(float(np.mean(ys == i)), 4) for i, name in enumerate(names)}
    return xs, ys, shares


def start_states(core, teacher, count: int) -> tuple[np.ndarray, np.ndarray]:
    """``count`` fresh starts of ``core``'s copies (each copy reset again and again from its
    own generator) and the teacher's action at each."""
    every = np.arange(core.n)
    xs, ys = [], []
    for _ in range(-(-count // core.n)):
        xs.append(core.reset(every).astype(np.float32))
        ys.append(teacher.act_batch(core.engine.state, core.plant))
    return np.concatenate(xs)[:count], np.concatenate(ys)[:count].astype(np.int64)


def fit_actor(
    policy: ActorCriticPolicy, xs: np.ndarray, ys: np.ndarray, mission: MissionConfig, seed: int,
    progress: Progress | None = None,
) -> dict[str, float]:
    """Fit ``policy``'s actor to the labels by cross-entropy; return the fit's figures
    (held-out agreement of the greedy student with the teacher, and losses)."""
    import torch

    ws = mission.train.warm_start
    gen = torch.Generator().manual_seed(seed)
    order = torch.randperm(len(xs), generator=gen)
    n_test = max(1, int(len(xs) * HELD_OUT))
    test, train = order[:n_test], order[n_test:]
    x = torch.as_tensor(xs)
    y = torch.as_tensor(ys)
    loss_value = clone_epochs(
        policy, actor_parameters(policy), train, gen, ws.batch_size,
        lambda idx: -policy.get_distribution(x[idx]).log_prob(y[idx]).mean(), ws, progress)
    with torch.no_grad():
        dist = policy.get_distribution(x[test])
        probs = dist.distribution.probs
        agree = float((probs.argmax(-1) == y[test]).float().mean())
        test_loss = float(-dist.log_prob(y[test]).mean())
    return {"train_loss": round(loss_value, 4), "held_out_loss": round(test_loss, 4),
            "held_out_agreement": round(agree, 4), "held_out_states": int(n_test)}


def clone_inputs(mission: MissionConfig, seed: int) -> dict:
    """Everything a clone depends on: the twin (the mission less reward, validation and
    packaging), the teacher and its settings, the learner's episodes, starts, envs and network,
    and the seed; not the learner's hyperparameters nor ``critic_updates``."""
    data = mission.model_dump(mode="json", by_alias=True, exclude={
        "validate_", "bundle", "downlink", "telemetry", "description", "tune", "reward"})
    train = {k: v for k, v in data.pop("train").items() if k not in _NOT_CLONE_INPUTS}
    train["warm_start"].pop("critic_updates", None)
    return {"mission": data, "train": train, "seed": seed}


def _cache_entry(mission: MissionConfig, seed: int) -> Path | None:
    root = os.environ.get(CACHE_ENV)
    if not root:
        return None
    from pipeline.rundir import stage_key

    return Path(root) / stage_key("warm_start", 1, clone_inputs(mission, seed), {})[:16]


def _load_clone(model: PPO, entry: Path, progress: Progress | None) -> dict | None:
    import torch

    try:
        summary = json.loads((entry / "warm_start.json").read_text(encoding="utf-8"))
        state = torch.load(entry / "policy.pt", weights_only=True)
    except (OSError, json.JSONDecodeError):
        return None
    model.policy.load_state_dict(state)
    model.policy.set_training_mode(False)
    if progress is not None:
        progress.log(f"train: warm start: the clone of the same inputs reused from {entry}")
    return {**summary, "reused_from": str(entry)}


def _keep_clone(model: PPO, entry: Path, summary: dict) -> None:
    import torch

    if entry.exists():
        return
    entry.parent.mkdir(parents=True, exist_ok=True)
    tmp = entry.with_name(f".{entry.name}.{uuid.uuid4().hex[:8]}.tmp")
    tmp.mkdir()
    torch.save(model.policy.state_dict(), tmp / "policy.pt")
    (tmp / "warm_start.json").write_text(json.dumps(summary, indent=2), encoding="utf-8")
    try:
        os.rename(tmp, entry)
    except OSError:  # another run kept the same clone first
        shutil.rmtree(tmp, ignore_errors=True)


def warm_start(model: PPO, mission: MissionConfig, seed: int, progress: Progress | None = None) -> dict:
    """Clone ``mission.train.warm_start``'s teacher into ``model``'s actor (in place) on the
    learner's training episodes; return what was done, for ``warm_start.json``. With
    :data:`CACHE_ENV` set, a clone of the same :func:`clone_inputs` is loaded instead."""
    entry = _cache_entry(mission, seed)
    if entry is not None:
        reused = _load_clone(model, entry, progress)
        if reused is not None:
            return reused
    ws = mission.train.warm_start
    started = time.time()
    xs, ys, shares = teacher_states(training_mission(mission), seed, progress)
    collected = time.time()
    if mission.train.algorithm == "recurrent_ppo":  # an LSTM actor learns along sequences
        from pipeline.training.recurrent import fit_recurrent_actor

        fit = fit_recurrent_actor(model.policy, xs, ys, mission, seed, progress, HELD_OUT)
    else:
        fit = fit_actor(model.policy, xs, ys, mission, seed, progress)
    summary = {
        "teacher": ws.teacher,
        "thresholds": dict(ws.thresholds),
        "states": int(len(xs)),
        "explore": ws.explore,
        "teacher_actions": shares,
        **fit,
        "collect_s": round(collected - started, 2),
        "fit_s": round(time.time() - collected, 2),
    }
    if progress is not None:
        progress.log(
            f"train: seed {seed}: warm start from the {ws.teacher} teacher on {len(xs)} states: "
            f"agrees on {fit['held_out_agreement']:.1%} of held-out states"
        )
    if entry is not None:
        _keep_clone(model, entry, summary)
    return summary
