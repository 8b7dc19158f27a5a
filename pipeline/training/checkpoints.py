"""Training checkpoints: the files of one seed's run, their meta and evaluation, the best of them.

A checkpoint is ``ckpt-<timesteps>.zip`` (the SB3 model) and ``ckpt-<timesteps>.json`` (the
policy meta plus its held-out evaluation). The json is written last, so a zip without it is not
a checkpoint. ``metrics.csv`` beside them holds the per-update training metrics up to the last
checkpoint.
"""

from __future__ import annotations

import csv
import io
import json
import platform
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from pipeline.progress import Progress
from pipeline.rundir import write_json_atomic, write_text_atomic
from pipeline.training.evaluation import EnvFactory, Evaluation, evaluate, greedy
from pipeline.training.trained import META_FORMAT, TrainedPolicy
from schemas.actions import action_masks
from schemas.mission import MissionConfig

if TYPE_CHECKING:
    from stable_baselines3 import PPO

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
    extra: dict[str, Any] = {}
    if t.algorithm == "recurrent_ppo":
        r = t.recurrent
        extra["recurrent"] = r.model_dump(mode="json")
        extra["probability"] = (f"the softmax after {r.steady_steps} decisions holding the input "
                                "from the zero state (flights carry the state along)")
    if t.algorithm == "dqn":
        extra["temperature"] = t.dqn.temperature
        extra["probability"] = (f"softmax(Q / {t.dqn.temperature:g}), Q in the learner's "
                                "scaled reward units")
    return {
        "format": META_FORMAT,
        "algorithm": t.algorithm,
        **extra,
        "masks": [m.model_dump(mode="json")
                  for m in action_masks(mission.actions, mission.observation_spec)],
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


def evaluation_row(seed: int, name: str, timesteps: int, ev: Evaluation, eval_s: float) -> dict:
    """One row of ``evaluation.csv`` (:data:`EVAL_FIELDS`)."""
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


def write_csv(path: Path, fields: tuple[str, ...], rows: list[dict]) -> None:
    """Write ``rows`` as CSV with the columns ``fields`` (atomically)."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(fields), extrasaction="ignore")
    writer.writeheader()
    writer.writerows(rows)
    write_text_atomic(path, buf.getvalue())


def read_csv(path: Path) -> list[dict]:
    """The rows of a CSV file (none when it does not exist)."""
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


def read_evaluation(zip_path: Path) -> dict[str, Any]:
    """The evaluation row saved with a checkpoint."""
    return json.loads(zip_path.with_suffix(".json").read_text())["evaluation"]


def flight_policy(model: Any, mission: MissionConfig, meta: dict[str, Any], path: Path) -> Any:
    """The policy as the flight bundle runs it (numpy, masks applied): what a checkpoint's
    evaluation flies."""
    from flight_bundle.inference import NumpyPolicy
    from pipeline.training.export import export_policy

    trained = TrainedPolicy(model=model, obs_spec=mission.observation_spec,
                            action_names=mission.action_spec.names, meta=meta, path=path)
    return NumpyPolicy(*export_policy(trained, mission.observation_spec, trained.action_names))


def save_checkpoint(
    model: PPO,
    mission: MissionConfig,
    seed: int,
    seed_dir: Path,
    metrics: list[dict],
    env_factory: EnvFactory,
    progress: Progress,
) -> dict:
    """Save ``model`` as a checkpoint, score it on the held-out episodes, return its row.

    The metrics so far go to the seed's ``metrics.csv``; the checkpoint's json (meta and
    evaluation) is written last and marks it complete.
    """
    steps = int(model.num_timesteps)
    name = f"ckpt-{steps:09d}"
    zip_path = seed_dir / f"{name}.zip"
    tmp = seed_dir / f".{name}.tmp.zip"
    model.save(tmp)
    meta = policy_meta(mission, seed, steps)
    started = time.time()
    flight = flight_policy(model, mission, meta, zip_path)
    if flight.recurrent is not None:  # the LSTM's state carried along each episode
        from pipeline.training.recurrent import carried_greedy

        act = carried_greedy(flight)
    else:
        act = greedy(flight)
    ev = evaluate(
        act,
        mission,
        mission.train.eval_episodes,
        env_factory=env_factory,
        duration_s=mission.train.eval_duration,
    )
    row = evaluation_row(seed, name, steps, ev, time.time() - started)
    write_csv(seed_dir / "metrics.csv", METRIC_FIELDS, metrics)
    meta["evaluation"] = row
    meta["failures"] = ev.failures
    tmp.replace(zip_path)
    write_json_atomic(zip_path.with_suffix(".json"), meta)  # last: marks it complete
    progress.log(
        f"train: seed {seed}: checkpoint at {steps} timesteps: survived "
        f"{ev.survived}/{ev.episodes}, mean return {ev.mean_return:.2f}, "
        f"actions {row['action_fractions']}"
    )
    return row


def best_checkpoint(seed_dir: Path) -> dict[str, Any]:
    """The seed's best checkpoint: highest survival rate, then mean return, then the earliest.

    Returns:
        Its path relative to the train dir, timesteps, survival rate, mean return, how many
        checkpoints competed, and its evaluation row.
    """
    rows = []
    for timesteps, zip_path in checkpoints(seed_dir):
        ev = read_evaluation(zip_path)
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
