"""Trials per hour on this machine: the local executor against Ray, side by side in one run.

The same sweep (lime, a learning-rate x seed grid on a small training budget) runs twice into
fresh storage dirs: once on the local executor (one trial after another, in this process) and
once on Ray (a private local instance, ``--cpus`` CPUs, one CPU per trial). Only the trials are
timed (twin + train per trial, as a sweep runs them; the best trial's validate/bundle is not).
Ray's figure includes starting and stopping its instance.

    .venv/bin/python benchmarks/trials_per_hour.py            # 4 trials, 4096 steps each
    .venv/bin/python benchmarks/trials_per_hour.py --trials 8 --timesteps 8192
    .venv/bin/python benchmarks/trials_per_hour.py --train-only   # twin stage stood in for

Needs the ``ray`` extra (``pip install -e '.[ray]'``) for the Ray half.
"""

from __future__ import annotations

import argparse
import json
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
    "train.warm_start.states=20000",
    "train.warm_start.epochs=2",
]


class PassTwin:
    """Stands in for the twin stage with ``--train-only`` (importable by Ray workers)."""

    name = "twin"
    needs = ()

    def config_key(self, mission):
        return mission.twin

    def run(self, ctx):
        return {}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=4, help="trials per executor (even)")
    parser.add_argument("--timesteps", type=int, default=4096, help="training steps per trial")
    parser.add_argument("--cpus", type=int, default=os.cpu_count() or 2, help="Ray CPUs")
    parser.add_argument("--executors", default="local,ray", help="comma list, in order")
    parser.add_argument(
        "--train-only", action="store_true",
        help="stand in for the twin stage (its check_env + baseline pass) and time training only",
    )
    args = parser.parse_args()

    from pipeline.sweep.driver import run_sweep
    from pipeline.sweep.executors import LocalExecutor, make_executor
    from pipeline.sweep.expand import expand
    from pipeline.sweep.table import TABLE_JSON
    from schemas.errors import StageError

    half = max(1, args.trials // 2)
    rates = ",".join(f"{3e-4 * (1 + i):.1e}" for i in range(half))
    seeds = "[" + ",".join(str(s) for s in range(max(1, args.trials // half))) + "]"
    overrides = [*SMALL, f"train.timesteps={args.timesteps}", f"train.learning_rate={rates}",
                 f"train.seeds={seeds}"]
    trials = expand([ROOT / "missions" / "lime.yaml"], overrides)
    stages = None
    if args.train_only:
        from pipeline.stages.train import TrainStage

        stages = [PassTwin(), TrainStage()]
    print(f"{len(trials)} trials x {args.timesteps} steps, lime, {os.cpu_count()} cores here"
          + (" (train stage only)" if args.train_only else ""))
    figures = {}
    for kind in args.executors.split(","):
        storage = Path(tempfile.mkdtemp(prefix=f"tph-{kind}-"))
        try:
            t0 = time.perf_counter()
            runner = LocalExecutor() if kind == "local" else make_executor(
                "ray", num_cpus=args.cpus, cpus_per_trial=1
            )
            try:
                result = run_sweep(trials, runner, storage / "sweep", finish_best=False,
                                   stages=stages)
            except StageError as exc:
                table = json.loads((storage / "sweep" / TABLE_JSON).read_text())
                errors = sorted({t["error"] for t in table["trials"]})
                raise SystemExit(f"{kind}: {exc}\n  " + "\n  ".join(errors)) from exc
            wall = time.perf_counter() - t0
        finally:
            shutil.rmtree(storage, ignore_errors=True)
        for row in result.rows:
            if row.status != "done":
                print(f"{kind}: trial {row.trial_id} failed: {row.error}")
        done = sum(r.status == "done" for r in result.rows)
        per_trial = sorted(r.wall_s for r in result.rows)
        figures[kind] = done / wall * 3600
        load = os.getloadavg()[0]
        print(
            f"{kind:>5}: {done}/{len(trials)} trials in {wall:6.1f} s -> "
            f"{figures[kind]:6.1f} trials/h (trial wall {per_trial[0]:.1f}-{per_trial[-1]:.1f} s, "
            f"load average {load:.1f})"
        )
    if figures.get("local") and "ray" in figures:
        print(f"ray / local: {figures['ray'] / figures['local']:.2f}x")


if __name__ == "__main__":
    main()
