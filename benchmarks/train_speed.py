"""Training speed on this machine: env steps per second, and wall time to a passing agent.

Prints, measured side by side in one run on the same mission:

1. the batched twin alone (random actions, ``train.n_envs`` copies): env steps/s;
2. PPO training throughput (rollout + update) for the mission's settings, the issue's
   calibration (minibatch 4096 x 5 epochs) and SB3's default (64 x 10), same number of updates;
3. unless ``--no-full``: the mission's whole train stage (held-out evaluation at every
   checkpoint), reporting the first checkpoint whose held-out survival reaches the rule-based
   policy's on the same episodes, and the wall time to it.

Usage::

    .venv/bin/python benchmarks/train_speed.py [MISSION] [--updates N] [--no-full] [OVERRIDES...]
"""

from __future__ import annotations

import argparse
import csv
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def env_only(mission, n_envs: int, steps: int = 300) -> float:
    from twin import make_vec_env

    vec = make_vec_env(mission, n_envs, seed=0, duration_s=mission.train.episode_duration)
    vec.reset()
    actions = np.random.default_rng(0).integers(0, vec.action_space.n, size=(steps, n_envs))
    t0 = time.perf_counter()
    for a in actions:
        vec.step(a)
    return n_envs * steps / (time.perf_counter() - t0)


def ppo_rate(mission, updates: int, batch_size: int, n_epochs: int) -> tuple[float, float]:
    """(env steps/s overall, fraction of time in gradient updates) for ``updates`` updates."""
    import torch
    import torch.nn as nn
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback

    from twin import make_vec_env

    t = mission.train
    torch.set_num_threads(t.torch_threads)
    vec = make_vec_env(mission, t.n_envs, seed=0, duration_s=t.episode_duration)
    model = PPO(
        "MlpPolicy", vec, n_steps=t.n_steps, batch_size=batch_size, n_epochs=n_epochs,
        learning_rate=t.learning_rate, gamma=t.gamma, ent_coef=t.ent_coef, seed=0, device="cpu",
        policy_kwargs={"net_arch": {"pi": list(t.net_arch), "vf": list(t.net_arch)},
                       "activation_fn": nn.Tanh},
    )

    class Clock(BaseCallback):
        def __init__(self):
            super().__init__()
            self.rollout_s = 0.0
            self._t = 0.0

        def _on_rollout_start(self):
            self._t = time.perf_counter()

        def _on_rollout_end(self):
            self.rollout_s += time.perf_counter() - self._t

        def _on_step(self):
            return True

    clock = Clock()
    steps = updates * t.n_envs * t.n_steps
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps, callback=clock)
    wall = time.perf_counter() - t0
    return steps / wall, 1.0 - clock.rollout_s / wall


def full_run(mission_path: str, overrides: list[str]) -> None:
    from pipeline.runner import run_pipeline
    from pipeline.stages.train import TrainStage
    from pipeline.stages.twin import TwinStage
    from schemas.loader import load_mission

    mission = load_mission(mission_path, overrides)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        results = run_pipeline(mission, Path(tmp), stages=[TwinStage(), TrainStage()])
        total = time.perf_counter() - t0
        twin_s = results[0].duration_s
        base = {r["policy"]: r for r in _rows(Path(tmp) / "twin" / "baselines.csv")}
        rule = float(base["rule-based"]["survival_rate"])
        evals = _rows(Path(tmp) / "train" / "evaluation.csv")
        metrics = _rows(Path(tmp) / "train" / "metrics.csv")
        print(f"full train stage: {total - twin_s:.0f} s for {mission.train.timesteps} steps "
              f"(twin stage {twin_s:.0f} s); rule-based survival {rule:.2f}")
        eval_s = 0.0
        for e in evals:
            eval_s += float(e["eval_s"])
            at = next((float(m["wall_s"]) for m in metrics
                       if int(m["timesteps"]) == int(e["timesteps"])), float("nan"))
            print(f"  checkpoint {int(e['timesteps']):>8} steps: survival "
                  f"{float(e['survival_rate']):.2f}, return {float(e['mean_return']):+.3f}, "
                  f"train wall {at:.0f} s + eval so far {eval_s:.0f} s")
        hit = next((e for e in evals if float(e["survival_rate"]) >= rule), None)
        if hit is None:
            print("  no checkpoint reached the rule-based policy's survival")
        else:
            at = next(float(m["wall_s"]) for m in metrics
                      if int(m["timesteps"]) == int(hit["timesteps"]))
            print(f"  first checkpoint >= rule-based: {int(hit['timesteps'])} steps, "
                  f"{at:.0f} s of training")


def _rows(path: Path) -> list[dict]:
    with path.open() as f:
        return list(csv.DictReader(f))


def main() -> None:
    from schemas.loader import load_mission

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("mission", nargs="?", default=str(ROOT / "missions" / "lime.yaml"))
    parser.add_argument("overrides", nargs="*")
    parser.add_argument("--updates", type=int, default=3)
    parser.add_argument("--no-full", action="store_true")
    args = parser.parse_args()
    mission = load_mission(args.mission, args.overrides)
    t = mission.train
    print(f"mission {mission.name}: {t.n_envs} envs x {t.n_steps} steps, batch {t.batch_size}, "
          f"{t.n_epochs} epochs, {t.torch_threads} torch thread(s)")
    print(f"twin alone ({t.n_envs} envs, random actions): {env_only(mission, t.n_envs):,.0f} "
          "env steps/s")
    settings = [(t.batch_size, t.n_epochs, "mission"), (4096, 5, "issue calibration"),
                (64, 10, "SB3 default")]
    rates = {}
    for batch, epochs, label in settings:
        rate, in_updates = ppo_rate(mission, args.updates, batch, epochs)
        rates[label] = rate
        print(f"PPO, {label}: batch {batch} x {epochs} epochs: {rate:,.0f} env steps/s "
              f"({in_updates:.0%} of the time in updates)")
    print(f"mission / SB3-default throughput: {rates['mission'] / rates['SB3 default']:.1f}x")
    if not args.no_full:
        full_run(args.mission, args.overrides)


if __name__ == "__main__":
    main()
