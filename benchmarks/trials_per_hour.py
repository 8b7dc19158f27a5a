"""Trials per hour on this machine: the local executor against Ray, side by side in one run.

The same sweep (lime, a learning-rate x seed grid on a small training budget) runs twice into
fresh storage dirs: once on the local executor (one trial after another, in this process) and
once on Ray (a private local instance, ``--cpus`` CPUs, one CPU per trial). Only the trials are
timed (twin + train per trial, as a sweep runs them; the best trial's validate/bundle is not).
Ray's figure includes starting and stopping its instance.

    .venv/bin/python benchmarks/trials_per_hour.py            # 4 trials, 4096 steps each
    .venv/bin/python benchmarks/trials_per_hour.py --trials 8 --timesteps 8192

Needs the ``ray`` extra (``pip install -e '.[ray]'``) for the Ray half.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

SMALL = [
    "train.n_envs=8",
    "train.n_steps=128",
    "train.batch_size=1024",
    "train.n_epochs=2",
    "train.checkpoint_every_episodes=4",
    "train.eval_episodes=4",
    "train.torch_threads=1",
    'train.episode_duration="2 day"',
    'episode.duration="5 day"',
]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=4, help="trials per executor (even)")
    parser.add_argument("--timesteps", type=int, default=4096, help="training steps per trial")
    parser.add_argument("--cpus", type=int, default=os.cpu_count() or 2, help="Ray CPUs")
    args = parser.parse_args()

    from pipeline.executors import LocalExecutor, make_executor
    from pipeline.sweep import expand, run_sweep

    half = max(1, args.trials // 2)
    rates = ",".join(f"{3e-4 * (1 + i):.1e}" for i in range(half))
    seeds = "[" + ",".join(str(s) for s in range(max(1, args.trials // half))) + "]"
    overrides = [*SMALL, f"train.timesteps={args.timesteps}", f"train.learning_rate={rates}",
                 f"train.seeds={seeds}"]
    trials = expand([ROOT / "missions" / "lime.yaml"], overrides)
    print(f"{len(trials)} trials x {args.timesteps} steps, lime, {os.cpu_count()} cores here")
    figures = {}
    for kind in ("local", "ray"):
        storage = Path(tempfile.mkdtemp(prefix=f"tph-{kind}-"))
        try:
            t0 = time.perf_counter()
            runner = LocalExecutor() if kind == "local" else make_executor(
                "ray", num_cpus=args.cpus, cpus_per_trial=1
            )
            result = run_sweep(trials, runner, storage / "sweep", finish_best=False)
            wall = time.perf_counter() - t0
        finally:
            shutil.rmtree(storage, ignore_errors=True)
        done = sum(r.status == "done" for r in result.rows)
        per_trial = sorted(r.wall_s for r in result.rows)
        figures[kind] = done / wall * 3600
        print(
            f"{kind:>5}: {done}/{len(trials)} trials in {wall:6.1f} s -> "
            f"{figures[kind]:6.1f} trials/h (trial wall {per_trial[0]:.1f}-{per_trial[-1]:.1f} s)"
        )
    if figures.get("local"):
        print(f"ray / local: {figures['ray'] / figures['local']:.2f}x")


if __name__ == "__main__":
    main()
