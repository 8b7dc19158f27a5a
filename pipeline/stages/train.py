"""The train stage: PPO (stable-baselines3) on the twin's batched vector env.

Training episodes are cut at ``train.episode_duration`` with random starts; every checkpoint is
evaluated on ``train.eval_episodes`` held-out seeded episodes of ``train.eval_duration``
(default: full length), and the best policy is chosen by survival rate first, then mean
return. With several ``train.seeds`` this is each seed's candidate: the validate stage gates
every seed's and flies the best by the gate (:func:`pipeline.stages.validate.choose_seed`).
A killed run (even ``kill -9``) continues
from its last checkpoint when the same command runs again.

Output layout (the stage's dir)::

    best/policy.zip              the chosen policy (SB3 zip; loads with pipeline.training.trained)
    best/meta.json               observation spec, action names, resolved mission, seed,
                                 sb3/torch versions, and why it was chosen with its numbers
    checkpoints/seed-<s>/ckpt-<timesteps>.zip + .json   every checkpoint; the json is the meta
                                 plus its evaluation; it is written last, so a zip without it
                                 is not a checkpoint
    checkpoints/seed-<s>/metrics.csv   per-update training metrics up to the last checkpoint
    checkpoints/seed-<s>/done.json     written when the seed's budget is spent
    checkpoints/seed-<s>/warm_start.json   with ``train.warm_start``: the teacher, its states and
                                 the clone's held-out agreement (the clone is ckpt-000000000)
    metrics.csv                  training metrics per update, all seeds (column ``seed``)
    evaluation.csv               every checkpoint's evaluation, all seeds
    seeds.csv                    per seed: the best checkpoint and its numbers (the spread)
    learning_curve.png           return and survival rate against timesteps
    tensorboard/                 only with ``train.tensorboard: true``

Checkpoint cadence: ``train.checkpoint_every_episodes`` counts training episodes summed over all
envs (``episode_duration / decision_interval`` env steps each), rounded up to whole PPO
updates; the end of training is always a checkpoint.

The stage is the order of the work; the parts live in :mod:`pipeline.training`: the PPO wiring
(:mod:`~pipeline.training.ppo`), the learner's starts (:mod:`~pipeline.training.starts`), the
warm start, the SB3 callback (:mod:`~pipeline.training.callback`), checkpoints and their
evaluation (:mod:`~pipeline.training.checkpoints`) and the learning curve
(:mod:`~pipeline.training.curves`).
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path
from typing import Any

from pipeline.rundir import write_json_atomic
from pipeline.stages.base import StageContext
from pipeline.training.algorithms import algorithm
from pipeline.training.checkpoints import (
    EVAL_FIELDS,
    METRIC_FIELDS,
    best_checkpoint,
    checkpoints,
    read_csv,
    read_evaluation,
    write_csv,
)
from pipeline.training.curves import learning_curve
from pipeline.training.evaluation import EVAL_SEED, EnvFactory, twin_vec_env
from pipeline.training.starts import training_mission
from schemas.errors import StageError
from schemas.mission import MissionConfig


class TrainStage:
    """PPO training with checkpoints, held-out evaluation, best-policy choice and resume."""

    name = "train"
    needs = ("twin",)
    resumable = True
    version = 1

    def __init__(self, env_factory: EnvFactory | None = None):
        self.env_factory = env_factory or twin_vec_env

    def config_key(self, mission: MissionConfig) -> Any:
        """Everything the env and the learner see: the mission less the later stages' settings."""
        return mission.model_dump(
            mode="json",
            by_alias=True,
            exclude={"validate_", "bundle", "downlink", "telemetry", "description"},
        )

    def run(self, ctx: StageContext) -> dict[str, Any]:
        import torch

        mission = ctx.mission
        settings = mission.train
        torch.set_num_threads(settings.torch_threads)
        if settings.tensorboard:
            try:
                import tensorboard  # noqa: F401
            except ImportError as exc:
                raise StageError(
                    "train.tensorboard: true needs the tensorboard package; hint: "
                    "`pip install tensorboard`, or set train.tensorboard=false"
                ) from exc
        out = ctx.out_dir
        if not algorithm(settings.algorithm).learns:
            return _fly_rule(ctx, self.env_factory, _rule_based(ctx.inputs.get("twin")))
        if settings.warm_start is not None and not algorithm(settings.algorithm).has_actor:
            ctx.progress.log(f"train: {settings.algorithm} has no actor to clone the rule into: "
                             "train.warm_start is skipped")
        per_seed = []
        for seed in settings.seeds:
            per_seed.append(self._train_seed(ctx, seed))
        return _finish(out, mission, per_seed, _rule_based(ctx.inputs.get("twin")))

    def _train_seed(self, ctx: StageContext, seed: int) -> dict[str, Any]:
        from pipeline.training.callback import TrainingCallback
        from pipeline.training.learner import learner_env, new_model, resumed_model

        mission = ctx.mission
        t = mission.train
        seed_dir = ctx.out_dir / "checkpoints" / f"seed-{seed}"
        seed_dir.mkdir(parents=True, exist_ok=True)
        done = seed_dir / "done.json"
        if done.is_file():
            ctx.progress.log(f"train: seed {seed} already finished, kept")
            return json.loads(done.read_text(encoding="utf-8"))
        steps_per_episode = max(1, round(t.episode_duration / mission.episode.decision_interval))
        per_update = t.n_envs * t.n_steps
        every_updates = max(1, math.ceil(t.checkpoint_every_episodes * steps_per_episode / per_update))
        vec = learner_env(
            self.env_factory, training_mission(mission), t.n_envs, seed, t.episode_duration
        )
        try:
            found = checkpoints(seed_dir)
            tb = str(ctx.out_dir / "tensorboard") if t.tensorboard else None
            if found:
                timesteps, zip_path = found[-1]
                model = resumed_model(t, zip_path, vec, seed, timesteps, tb)
                metrics = [r for r in read_csv(seed_dir / "metrics.csv")
                           if int(r["timesteps"]) <= timesteps]
                ctx.progress.log(
                    f"train: seed {seed}: resuming from checkpoint {zip_path.name} "
                    f"at {timesteps} timesteps"
                )
                start = int(model.num_timesteps)
            else:
                model, start, metrics = new_model(t, vec, seed, tb), 0, []
            evals = [read_evaluation(p) for _, p in checkpoints(seed_dir)]
            callback = TrainingCallback(
                mission, seed, seed_dir, every_updates, metrics, evals, self.env_factory,
                ctx.progress,
            )
            if t.warm_start is not None and algorithm(t.algorithm).has_actor:
                callback.frozen_until = t.warm_start.critic_updates * per_update
                if not checkpoints(seed_dir):
                    from pipeline.training.warm_start import warm_start

                    summary = warm_start(model, mission, seed, ctx.progress)
                    write_json_atomic(seed_dir / "warm_start.json", summary)
                    callback.checkpoint(model)  # checkpoint 0: the cloned teacher, scored
            bar = ctx.progress.task(f"train seed {seed}", total=t.timesteps)
            bar.update(start)
            callback.bar = bar
            remaining = t.timesteps - start
            if remaining > 0:
                model.learn(
                    total_timesteps=remaining,
                    callback=callback,
                    reset_num_timesteps=start == 0,
                    progress_bar=False,
                )
            if not checkpoints(seed_dir) or checkpoints(seed_dir)[-1][0] < model.num_timesteps:
                callback.checkpoint(model)
            bar.done()
        finally:
            vec.close()
        ranked = best_checkpoint(seed_dir)
        result = {"seed": seed, "resumed_from": start, **ranked}
        write_json_atomic(done, result)
        return result


def _finish(
    out: Path, mission: MissionConfig, per_seed: list[dict], rule: float | None
) -> dict[str, Any]:
    """Copy the best seed's best checkpoint to ``best/``, gather the tables and the curve."""
    best = max(per_seed, key=lambda r: (r["survival_rate"], r["mean_return"]))
    best_dir = out / "best"
    best_dir.mkdir(exist_ok=True)
    src = out / best["checkpoint"]
    shutil.copyfile(src, best_dir / "policy.zip")
    meta = json.loads(src.with_suffix(".json").read_text(encoding="utf-8"))
    episodes = best["evaluation"]["episodes"]
    meta["chosen"] = {
        "rule": "highest survival rate on held-out episodes, then highest mean return "
        "(then the earliest checkpoint)",
        "checkpoint": best["checkpoint"],
        "seed": best["seed"],
        "timesteps": best["timesteps"],
        "survival_rate": best["survival_rate"],
        "survived": f"{best['evaluation']['survived']}/{episodes}",
        "mean_return": best["mean_return"],
        "candidates": sum(r["candidates"] for r in per_seed),
        "eval_seeds": f"{EVAL_SEED}..{EVAL_SEED + episodes - 1}",
        "seeds": {str(r["seed"]): [r["survival_rate"], r["mean_return"]] for r in per_seed},
    }
    write_json_atomic(best_dir / "meta.json", meta)
    metrics, evals, seeds = [], [], []
    for r in per_seed:
        seed_dir = out / "checkpoints" / f"seed-{r['seed']}"
        metrics += read_csv(seed_dir / "metrics.csv")
        for _, zip_path in checkpoints(seed_dir):
            evals.append(read_evaluation(zip_path))
        seeds.append({k: r[k] for k in ("seed", "checkpoint", "timesteps", "survival_rate",
                                         "mean_return", "resumed_from")})
    write_csv(out / "metrics.csv", METRIC_FIELDS, metrics)
    write_csv(out / "evaluation.csv", EVAL_FIELDS, evals)
    write_csv(out / "seeds.csv", tuple(seeds[0]), seeds)
    learning_curve(metrics, evals, out / "learning_curve.png", mission.name)
    rates = [r["survival_rate"] for r in per_seed]
    resumed = [r["resumed_from"] for r in per_seed if r["resumed_from"]]
    return {
        "artifacts": {
            "policy": "best/policy.zip",
            "meta": "best/meta.json",
            "learning_curve": "learning_curve.png",
            "evaluation": "evaluation.csv",
            "metrics": "metrics.csv",
        },
        "metrics": {
            "best_seed": best["seed"],
            "best_timesteps": best["timesteps"],
            "survival_rate": best["survival_rate"],
            "mean_return": round(best["mean_return"], 3),
            "seed_survival_min": min(rates),
            "seed_survival_max": max(rates),
            "resumed_from": resumed[0] if resumed else 0,
            **({"rule_based_survival": rule} if rule is not None else {}),
        },
    }


def _fly_rule(ctx: StageContext, env_factory: EnvFactory, rule: float | None) -> dict[str, Any]:
    """``train.algorithm: rule_based``: the rule as ``best/meta.json``, scored, no training."""
    from pipeline.training.rule import rule_meta, score_rule

    best_dir = ctx.out_dir / "best"
    best_dir.mkdir(parents=True, exist_ok=True)
    meta = rule_meta(ctx.mission)
    row = score_rule(ctx.mission, meta, best_dir / "policy.zip", env_factory, ctx.progress)
    meta["chosen"] = {"rule": "rule_based: the mission's rule, nothing trained",
                      "survival_rate": row["survival_rate"], "mean_return": row["mean_return"]}
    write_json_atomic(best_dir / "meta.json", meta)
    write_csv(ctx.out_dir / "evaluation.csv", EVAL_FIELDS, [row])
    write_csv(ctx.out_dir / "metrics.csv", METRIC_FIELDS, [])
    return {
        "artifacts": {"meta": "best/meta.json", "evaluation": "evaluation.csv",
                      "metrics": "metrics.csv"},
        "metrics": {
            "algorithm": "rule_based",
            "survival_rate": row["survival_rate"],
            "mean_return": row["mean_return"],
            **({"rule_based_survival": rule} if rule is not None else {}),
        },
    }


def _rule_based(twin_dir: Path | None) -> float | None:
    """The rule-based policy's survival on the same held-out episodes (from the twin stage)."""
    try:
        baselines = json.loads((twin_dir / "twin.json").read_text(encoding="utf-8"))["baselines"]
    except (TypeError, OSError, KeyError, json.JSONDecodeError):
        return None
    return next((b["survival_rate"] for b in baselines if b["policy"] == "rule-based"), None)
