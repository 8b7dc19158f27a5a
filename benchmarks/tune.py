"""A real ``pipeline tune`` search: a mission with no ``train:`` section (the schema's defaults as
the starting point and the default search space), a wall-clock budget, and what it found.

Only the training budget is fixed for every trial (timesteps, checkpoint cadence, the
checkpoints' held-out evaluation), so that several trials fit the budget on a small machine;
the validate stage and its gate are the mission's own (defaults: 20 six-month survival
episodes). Prints every trial, the best one's gate and survival against the rule-based
policy, and its override file.

    .venv/bin/python benchmarks/tune.py                              # twou, 20 min
    .venv/bin/python benchmarks/tune.py --mission missions/sixu.yaml --budget-min 30
    .venv/bin/python benchmarks/tune.py --out /tmp/tune-twou         # rerun: resumes the study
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
    parser.add_argument("--mission", default=str(ROOT / "missions" / "twou.yaml"))
    parser.add_argument("--budget-min", type=float, default=20.0)
    parser.add_argument("--trials", type=int, default=40)
    parser.add_argument("--timesteps", type=int, default=262_144)
    parser.add_argument("--checkpoint-every-episodes", type=int, default=20)
    parser.add_argument("--eval-episodes", type=int, default=8)
    parser.add_argument("--eval-duration", default="30 day")
    parser.add_argument("--executor", default="local", choices=("local", "ray"))
    parser.add_argument("--out", default=None, help="Tune dir (default: a fresh temp dir).")
    args = parser.parse_args()

    from pipeline.tune.study import run_study

    fixed = [
        f"train.timesteps={args.timesteps}",
        f"train.checkpoint_every_episodes={args.checkpoint_every_episodes}",
        f"train.eval_episodes={args.eval_episodes}",
        f'train.eval_duration="{args.eval_duration}"',
    ]
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="tune-bench-"))
    print(f"mission {args.mission}; fixed {' '.join(fixed)}; budget {args.budget_min:g} min; "
          f"executor {args.executor}; out {out}", flush=True)
    started = time.time()
    result = run_study(
        Path(args.mission), fixed, out, trials=args.trials, executor=args.executor,
        budget_s=args.budget_min * 60, log=lambda m: print(f"{time.time() - started:7.0f} s  {m}",
                                                           flush=True),
    )
    wall = time.time() - started
    states = [r.state for r in result.results]
    print(f"\n{len(result.results)} trials ({result.ran} run now) in {wall / 60:.1f} min: "
          f"{states.count('complete')} complete, {states.count('pruned')} pruned, "
          f"{states.count('failed')} failed; budget stopped: {result.budget_stopped}")
    print("rank trial state     gate    failed  survival vs rule  return   time  settings")
    for rank, r in enumerate(result.results, 1):
        gate = "-" if r.gate_passed is None else ("passed" if r.gate_passed else "FAILED")
        failed = "-" if r.failed_checks is None else f"{r.failed_checks}/{r.checks}"
        surv = "-" if r.agent_survival is None else (
            f"{100 * r.agent_survival:.0f} % vs {100 * (r.rule_survival or 0):.0f} %")
        ret = "-" if r.mean_return is None else f"{r.mean_return:.4g}"
        values = ", ".join(f"{k.removeprefix('train.')}={v}" for k, v in r.values.items())
        print(f"{rank:4d} {r.number:5d} {r.state:9s} {gate:7s} {failed:7s} {surv:17s} "
              f"{ret:8s} {r.wall_s:5.0f}  {values}")
    best = result.best
    print(f"\nbest: trial {best.number}: gate {'passed' if best.gate_passed else 'FAILED'} "
          f"({best.failed_checks} of {best.checks} checks failed), survival "
          f"{best.agent_survival} vs rule {best.rule_survival}")
    print(f"override file {result.override_file}:\n{result.override_file.read_text()}")


if __name__ == "__main__":
    main()
