"""The train stage: PPO (stable-baselines3) on the twin's batched vector env.

Training episodes are cut at ``train.episode_duration`` with random starts; every checkpoint is
evaluated on ``train.eval_episodes`` held-out seeded episodes of ``train.eval_duration``
(default: full length), and the best policy is chosen by survival rate first, then mean
return. A killed run (even ``kill -9``) continues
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
"""

from __future__ import annotations

import csv
import json
import math
import platform
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.rundir import write_json_atomic, write_text_atomic
from pipeline.stages.base import StageContext
from pipeline.training.evaluation import (
    EVAL_SEED,
    EnvFactory,
    Evaluation,
    evaluate,
    greedy,
    twin_vec_env,
)
from pipeline.training.trained import META_FORMAT, numpy_actor
from schemas.errors import StageError
from schemas.mission import MissionConfig

METRIC_FIELDS = (
    "seed", "update", "timesteps", "wall_s", "env_steps_per_s", "ep_return_mean", "ep_len_mean",
    "episodes", "train_survival", "entropy_loss", "policy_loss", "value_loss", "approx_kl",
    "clip_fraction", "explained_variance",
)
EVAL_FIELDS = (
    "seed", "checkpoint", "timesteps", "episodes", "survived", "survival_rate", "mean_return",
    "std_return", "mean_survival_days", "action_fractions", "eval_s",
)


def versions() -> dict[str, str]:
    """Library versions a checkpoint records."""
    import gymnasium
    import stable_baselines3
    import torch

    return {
        "stable_baselines3": stable_baselines3.__version__,
        "torch": torch.__version__,
        "gymnasium": gymnasium.__version__,
        "numpy": np.__version__,
        "python": platform.python_version(),
    }


def policy_meta(mission: MissionConfig, seed: int, timesteps: int) -> dict[str, Any]:
    """The meta every checkpoint and the best policy carry."""
    t = mission.train
    return {
        "format": META_FORMAT,
        "mission_name": mission.name,
        "observation_spec": mission.observation_spec.model_dump(mode="json"),
        "normalisation": "each observation component is its raw SI value divided by its scale "
        "in observation_spec (fixed; no running normaliser)",
        "action_names": list(mission.action_spec.names),
        "action_spec": mission.action_spec.model_dump(mode="json"),
        "network": {"net_arch": list(t.net_arch), "activation": t.activation},
        "seed": seed,
        "timesteps": timesteps,
        "versions": versions(),
        "mission": mission.model_dump(mode="json", by_alias=True),
    }


def _eval_row(seed: int, name: str, timesteps: int, ev: Evaluation, eval_s: float) -> dict:
    return {
        "seed": seed,
        "checkpoint": name,
        "timesteps": timesteps,
        "episodes": ev.episodes,
        "survived": ev.survived,
        "survival_rate": round(ev.survival_rate, 4),
        "mean_return": round(ev.mean_return, 4),
        "std_return": round(ev.std_return, 4),
        "mean_survival_days": round(ev.mean_survival_s / 86400.0, 3),
        "action_fractions": json.dumps({k: round(v, 3) for k, v in ev.action_fractions.items()}),
        "eval_s": round(eval_s, 2),
    }


def _write_csv(path: Path, fields: tuple[str, ...], rows: list[dict]) -> None:
    import io

    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(fields), extrasaction="ignore")
    writer.writeheader()
    writer.writerows(rows)
    write_text_atomic(path, buf.getvalue())


def _read_csv(path: Path) -> list[dict]:
    if not path.is_file():
        return []
    with path.open(newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def checkpoints(seed_dir: Path) -> list[tuple[int, Path]]:
    """Complete checkpoints (zip and json) of one seed, oldest first."""
    found = []
    for meta in seed_dir.glob("ckpt-*.json"):
        zip_path = meta.with_suffix(".zip")
        if zip_path.is_file():
            found.append((int(meta.stem.split("-")[1]), zip_path))
    return sorted(found)


def learning_rate_schedule(rate: float, schedule: str) -> Any:
    """SB3's learning rate: a float, or a function of the progress remaining (1 -> 0).

    SB3 computes the progress from the total timesteps of the whole run, also on resume
    (``reset_num_timesteps=False``), so a resumed run continues the same line.
    """
    if schedule == "constant":
        return rate

    def linear(progress_remaining: float) -> float:
        return rate * (0.1 + 0.9 * progress_remaining)

    return linear


def training_mission(mission: MissionConfig) -> MissionConfig:
    """The mission the learner's episodes fly: ``train.starts`` replaces the initial conditions.

    Held-out evaluation keeps ``mission`` itself, so checkpoints are scored on nominal starts.
    """
    starts = mission.train.starts
    update: dict[str, Any] = {}
    if starts.battery_charge is not None:
        update["battery"] = mission.battery.model_copy(
            update={"initial_charge": starts.battery_charge}
        )
    initial: dict[str, Any] = {}
    if starts.wheel_speed_fraction is not None:
        initial["wheel_speed_fraction"] = starts.wheel_speed_fraction
    if starts.max_body_rate is not None:
        initial["max_body_rate"] = starts.max_body_rate
    if initial:
        update["episode"] = mission.episode.model_copy(
            update={"initial": mission.episode.initial.model_copy(update=initial)}
        )
    return mission.model_copy(update=update) if update else mission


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
        per_seed = []
        for seed in settings.seeds:
            per_seed.append(self._train_seed(ctx, seed))
        return self._finish(out, mission, per_seed, _rule_based(ctx.inputs.get("twin")))

    # -- one seed ----------------------------------------------------------------------------

    def _train_seed(self, ctx: StageContext, seed: int) -> dict[str, Any]:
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
        vec = self._vec_env(training_mission(mission), t.n_envs, seed, t.episode_duration)
        try:
            model, start, metrics = self._model(ctx, vec, seed, seed_dir)
            evals = [json.loads(p.with_suffix(".json").read_text())["evaluation"]
                     for _, p in checkpoints(seed_dir)]
            callback = _Callback(self, ctx, seed, seed_dir, every_updates, metrics, evals, None)
            if t.warm_start is not None:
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
        ranked = self._best_of(seed_dir)
        result = {"seed": seed, "resumed_from": start, **ranked}
        write_json_atomic(done, result)
        return result

    def _vec_env(self, mission: MissionConfig, n: int, seed: int, duration_s: float):
        from stable_baselines3.common.vec_env import VecEnvWrapper, VecMonitor

        class ScaleReward(VecEnvWrapper):
            """Multiplies rewards for the learner; VecMonitor inside keeps raw returns."""

            def __init__(self, venv, scale: float):
                super().__init__(venv)
                self.scale = scale

            def reset(self):
                return self.venv.reset()

            def step_wait(self):
                obs, reward, done, infos = self.venv.step_wait()
                return obs, reward * self.scale, done, infos

        vec = VecMonitor(self.env_factory(mission, n, seed, duration_s))
        scale = mission.train.reward_scale
        if scale is None:
            scale = duration_s / mission.episode.decision_interval
        return ScaleReward(vec, float(scale))

    def _model(self, ctx: StageContext, vec: Any, seed: int, seed_dir: Path):
        import torch.nn as nn
        from stable_baselines3 import PPO

        t = ctx.mission.train
        found = checkpoints(seed_dir)
        tb = str(ctx.out_dir / "tensorboard") if t.tensorboard else None
        if found:
            timesteps, zip_path = found[-1]
            model = PPO.load(zip_path, env=vec, device="cpu", tensorboard_log=tb)
            model.set_random_seed(seed + timesteps)
            metrics = [r for r in _read_csv(seed_dir / "metrics.csv") if int(r["timesteps"]) <= timesteps]
            ctx.progress.log(
                f"train: seed {seed}: resuming from checkpoint {zip_path.name} "
                f"at {timesteps} timesteps"
            )
            return model, int(model.num_timesteps), metrics
        batch = min(t.batch_size, t.n_envs * t.n_steps)
        model = PPO(
            "MlpPolicy",
            vec,
            learning_rate=learning_rate_schedule(t.learning_rate, t.lr_schedule),
            n_steps=t.n_steps,
            batch_size=batch,
            n_epochs=t.n_epochs,
            gamma=t.gamma,
            gae_lambda=t.gae_lambda,
            ent_coef=t.ent_coef,
            clip_range=t.clip_range,
            policy_kwargs={
                "net_arch": {"pi": list(t.net_arch), "vf": list(t.net_arch)},
                "activation_fn": nn.Tanh if t.activation == "tanh" else nn.ReLU,
            },
            seed=seed,
            device="cpu",
            verbose=0,
            tensorboard_log=tb,
        )
        return model, 0, []

    def _best_of(self, seed_dir: Path) -> dict[str, Any]:
        rows = []
        for timesteps, zip_path in checkpoints(seed_dir):
            ev = json.loads(zip_path.with_suffix(".json").read_text())["evaluation"]
            rows.append((float(ev["survival_rate"]), float(ev["mean_return"]), timesteps, zip_path, ev))
        survival, ret, timesteps, zip_path, ev = max(rows, key=lambda r: (r[0], r[1], -r[2]))
        return {
            "checkpoint": str(zip_path.relative_to(seed_dir.parent.parent)),
            "timesteps": timesteps,
            "survival_rate": survival,
            "mean_return": ret,
            "candidates": len(rows),
            "evaluation": ev,
        }

    # -- all seeds -----------------------------------------------------------------------------

    def _finish(
        self, out: Path, mission: MissionConfig, per_seed: list[dict], rule: float | None
    ) -> dict[str, Any]:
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
            metrics += _read_csv(seed_dir / "metrics.csv")
            for _, zip_path in checkpoints(seed_dir):
                evals.append(json.loads(zip_path.with_suffix(".json").read_text())["evaluation"])
            seeds.append({k: r[k] for k in ("seed", "checkpoint", "timesteps", "survival_rate",
                                             "mean_return", "resumed_from")})
        _write_csv(out / "metrics.csv", METRIC_FIELDS, metrics)
        _write_csv(out / "evaluation.csv", EVAL_FIELDS, evals)
        _write_csv(out / "seeds.csv", tuple(seeds[0]), seeds)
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


def _rule_based(twin_dir: Path | None) -> float | None:
    """The rule-based policy's survival on the same held-out episodes (from the twin stage)."""
    try:
        baselines = json.loads((twin_dir / "twin.json").read_text(encoding="utf-8"))["baselines"]
    except (TypeError, OSError, KeyError, json.JSONDecodeError):
        return None
    return next((b["survival_rate"] for b in baselines if b["policy"] == "rule-based"), None)


def learning_curve(metrics: list[dict], evals: list[dict], path: Path, title: str) -> None:
    """Plot training return and held-out survival rate / return against timesteps (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def num(rows: list[dict], key: str) -> np.ndarray:
        return np.array([float(r[key]) if r[key] not in ("", None) else np.nan for r in rows])

    fig, (ax_ret, ax_surv) = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True)
    for seed in sorted({int(r["seed"]) for r in metrics} | {int(r["seed"]) for r in evals}):
        m = [r for r in metrics if int(r["seed"]) == seed]
        e = [r for r in evals if int(r["seed"]) == seed]
        if m:
            ax_ret.plot(num(m, "timesteps"), num(m, "ep_return_mean"), lw=1, alpha=0.6,
                        label=f"seed {seed}: training episodes")
        if e:
            line = ax_ret.plot(num(e, "timesteps"), num(e, "mean_return"), "o-",
                               label=f"seed {seed}: held-out six-month episodes")
            ax_surv.plot(num(e, "timesteps"), num(e, "survival_rate"), "o-",
                         color=line[0].get_color(), label=f"seed {seed}")
        if m:
            ax_surv.plot(num(m, "timesteps"), num(m, "train_survival"), lw=1, alpha=0.4,
                         label=f"seed {seed}: training episodes")
    ax_ret.set_ylabel("mean episode return")
    ax_ret.legend(fontsize=7)
    ax_ret.grid(alpha=0.3)
    ax_surv.set_ylabel("survival rate")
    ax_surv.set_ylim(-0.05, 1.05)
    ax_surv.set_xlabel("timesteps")
    ax_surv.legend(fontsize=7)
    ax_surv.grid(alpha=0.3)
    fig.suptitle(f"{title}: PPO learning curve")
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)


def _make_callback_class():
    from stable_baselines3.common.callbacks import BaseCallback

    class Callback(BaseCallback):
        def __init__(self, stage, ctx, seed, seed_dir, every_updates, metrics, evals, bar):
            super().__init__(verbose=0)
            self.stage = stage
            self.ctx = ctx
            self.seed = seed
            self.seed_dir = seed_dir
            self.every = every_updates
            self.metrics = metrics
            self.evals = evals
            self.bar = bar
            self.t0 = time.time()
            self.last_t = None
            self.last_steps = None
            self.updates = len(metrics)
            self.ended = 0
            self.failed = 0
            #: The actor stays frozen while the timesteps are at most this (warm start).
            self.frozen_until = 0

        def _on_training_start(self) -> None:
            self.last_t = time.time()
            self.last_steps = self.model.num_timesteps

        def _on_step(self) -> bool:
            dones = self.locals["dones"]
            if dones.any():
                for i in np.flatnonzero(dones):
                    self.ended += 1
                    if self.locals["infos"][i].get("failure"):
                        self.failed += 1
            return True

        def _on_rollout_end(self) -> None:
            model = self.model
            now = time.time()
            steps = model.num_timesteps
            if self.frozen_until:
                # Called before the update on this rollout: freeze or free the actor for it.
                from pipeline.training.warm_start import actor_parameters

                for p in actor_parameters(model.policy):
                    p.requires_grad_(steps > self.frozen_until)
            rate = (steps - self.last_steps) / max(now - self.last_t, 1e-9)
            self.last_t, self.last_steps = now, steps
            self.updates += 1
            buf = list(model.ep_info_buffer)
            logged = model.logger.name_to_value
            row = {
                "seed": self.seed,
                "update": self.updates,
                "timesteps": steps,
                "wall_s": round(now - self.t0, 2),
                "env_steps_per_s": round(rate, 1),
                "ep_return_mean": round(float(np.mean([e["r"] for e in buf])), 4) if buf else "",
                "ep_len_mean": round(float(np.mean([e["l"] for e in buf])), 1) if buf else "",
                "episodes": self.ended,
                "train_survival": round(1 - self.failed / self.ended, 4) if self.ended else "",
            }
            for key, logged_as in (
                ("entropy_loss", "entropy_loss"),
                ("policy_loss", "policy_gradient_loss"),
                ("value_loss", "value_loss"),
                ("approx_kl", "approx_kl"),
                ("clip_fraction", "clip_fraction"),
                ("explained_variance", "explained_variance"),
            ):
                value = logged.get(f"train/{logged_as}")
                row[key] = round(float(value), 6) if value is not None else ""
            self.metrics.append(row)
            self.ended = self.failed = 0
            self.bar.update(steps)
            if self.updates % self.every == 0:
                self.checkpoint(model)

        def checkpoint(self, model) -> None:
            ctx = self.ctx
            steps = int(model.num_timesteps)
            name = f"ckpt-{steps:09d}"
            zip_path = self.seed_dir / f"{name}.zip"
            tmp = self.seed_dir / f".{name}.tmp.zip"
            model.save(tmp)
            started = time.time()
            ev = evaluate(
                greedy(numpy_actor(model)),
                ctx.mission,
                ctx.mission.train.eval_episodes,
                env_factory=self.stage.env_factory,
                duration_s=ctx.mission.train.eval_duration,
            )
            row = _eval_row(self.seed, name, steps, ev, time.time() - started)
            _write_csv(self.seed_dir / "metrics.csv", METRIC_FIELDS, self.metrics)
            meta = policy_meta(ctx.mission, self.seed, steps)
            meta["evaluation"] = row
            meta["failures"] = ev.failures
            tmp.replace(zip_path)
            write_json_atomic(zip_path.with_suffix(".json"), meta)  # last: marks it complete
            self.evals.append(row)
            ctx.progress.log(
                f"train: seed {self.seed}: checkpoint at {steps} timesteps: survived "
                f"{ev.survived}/{ev.episodes}, mean return {ev.mean_return:.2f}, "
                f"actions {row['action_fractions']}"
            )

    return Callback


def _Callback(*args):  # noqa: N802 - a class factory, named like the class it builds
    return _make_callback_class()(*args)
