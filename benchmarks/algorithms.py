"""The algorithm comparison on lime: one trial per ``train.algorithm``, same gate for each.

    .venv/bin/python benchmarks/algorithms.py [--algorithms ppo,a2c,dqn,maskable_ppo,rule_based]
        [--timesteps 200000] [--out DIR] [OVERRIDE ...]

Runs the sweep ``pipeline run missions/lime.yaml train.algorithm=...`` on the local executor
(one seed each: lime's ``train.seeds``), which trains every algorithm, then validates each
trial, exports its bundle and times the runtime's cycle (:mod:`pipeline.sweep.compare`), and
prints the comparison table (also ``comparison.md`` in the sweep dir). ``--timesteps`` cuts
every algorithm's budget alike; further overrides (e.g. ``validate.survival_duration="60 day"``)
apply to every trial. The table says which budget it ran with.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algorithms", default="ppo,a2c,dqn,maskable_ppo,rule_based")
    parser.add_argument("--timesteps", type=int, default=None,
                        help="train.timesteps for every algorithm (default: lime's)")
    parser.add_argument("--mission", default=str(ROOT / "missions" / "lime.yaml"))
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("overrides", nargs="*")
    args = parser.parse_args()

    from pipeline.progress import NullProgress
    from pipeline.sweep.compare import COMPARE_MD, compare_algorithms, is_algorithm_sweep
    from pipeline.sweep.driver import run_sweep
    from pipeline.sweep.executors import make_executor, worker
    from pipeline.sweep.expand import expand

    overrides = [f"train.algorithm={args.algorithms}", *args.overrides]
    if args.timesteps is not None:
        overrides.append(f"train.timesteps={args.timesteps}")
    trials = expand([args.mission], overrides)
    out = args.out or Path(tempfile.mkdtemp(prefix="algorithms-"))
    t0 = time.perf_counter()
    result = run_sweep(trials, make_executor("local"), out, log=print, finish_best=False,
                       progress=NullProgress())
    if not is_algorithm_sweep(trials):  # one algorithm: the sweep compares nothing itself
        all_stages, _before, _after = worker.trial_stages(None)
        compare_algorithms(trials, result.rows, all_stages, result.sweep_dir, print)
    wall = time.perf_counter() - t0
    print(f"\nalgorithm comparison ({Path(args.mission).stem}; overrides: "
          f"{' '.join(overrides)}; one seed each; sweep wall {wall:.0f} s; {result.sweep_dir})")
    print((result.sweep_dir / COMPARE_MD).read_text(encoding="utf-8"))


if __name__ == "__main__":
    main()
