"""A real ``pipeline tune`` search: a mission with no ``train:`` section (the schema's defaults as
the starting point and the default search space), a wall-clock budget, and what it found.

Only the training budget is fixed for every trial (timesteps, checkpoint cadence, the
checkpoints' held-out evaluation), so that several trials fit the budget on a small machine.
Each trial is ranked on its screen (``tune.screen``: the validate stage on fewer, shorter
survival episodes, the gate's cases and thresholds otherwise); the best trial whose screen
passed is then validated in full (the mission's own validate section: 20 six-month episodes by
default), and only that full gate says whether a configuration passes. ``--no-screen`` runs
the full validate stage in every trial (the search without screening, for comparison).
Prints every trial with its train, screen and full validate times, the best one's verdicts,
and its override file.

    .venv/bin/python benchmarks/tune.py --budget "30 min"          # twou
    .venv/bin/python benchmarks/tune.py --mission missions/sixu.yaml --budget "30 min"
    .venv/bin/python benchmarks/tune.py --out /tmp/tune-twou         # rerun: resumes the study
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _stage_s(run_dir: str, name: str) -> float | None:
    try:
        run = json.loads((Path(run_dir) / "run.json").read_text(encoding="utf-8"))
    except (OSError, json.JSONDecodeError):
        return None
    for stage in run.get("stages", []):
        if stage["name"] == name and stage["status"] in ("ran", "resumed"):
            return stage["duration_s"]
    path = Path(run_dir) / name / "stage.json"
    if path.is_file():
        return json.loads(path.read_text(encoding="utf-8")).get("duration_s")
    return None


def _fmt(x: float | None) -> str:
    return "-" if x is None else f"{x:.0f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mission", default=str(ROOT / "missions" / "twou.yaml"))
    parser.add_argument("--budget", default="30 min", help='Wall-clock budget ("30 min").')
    parser.add_argument("--trials", type=int, default=40)
    parser.add_argument("--timesteps", type=int, default=262_144)
    parser.add_argument("--checkpoint-every-episodes", type=int, default=20)
    parser.add_argument("--eval-episodes", type=int, default=8)
    parser.add_argument("--eval-duration", default="30 day")
    parser.add_argument("--no-screen", action="store_true",
                        help="Every trial runs the full validate stage (tune.screen=null).")
    parser.add_argument("--executor", default="local", choices=("local", "ray"))
    parser.add_argument("--out", default=None, help="Tune dir (default: a fresh temp dir).")
    parser.add_argument("extra", nargs="*", help="More fixed overrides (train.warm_start.states=...).")
    args = parser.parse_args()

    from pipeline.tune.study import run_study
    from schemas.quantity import parse_quantity

    budget_s = parse_quantity(args.budget, "time")
    fixed = [
        f"train.timesteps={args.timesteps}",
        f"train.checkpoint_every_episodes={args.checkpoint_every_episodes}",
        f"train.eval_episodes={args.eval_episodes}",
        f'train.eval_duration="{args.eval_duration}"',
        *(["tune.screen=null"] if args.no_screen else []),
        *args.extra,
    ]
    out = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="tune-bench-"))
    print(f"mission {args.mission}; fixed {' '.join(fixed)}; budget {args.budget}; "
          f"executor {args.executor}; out {out}", flush=True)
    started = time.time()
    result = run_study(
        Path(args.mission), fixed, out, trials=args.trials, executor=args.executor,
        budget_s=budget_s, log=lambda m: print(f"{time.time() - started:7.0f} s  {m}",
                                               flush=True),
    )
    wall = time.time() - started
    states = [r.state for r in result.results]
    print(f"\n{len(result.results)} trials ({result.ran} run now) in {wall / 60:.1f} min: "
          f"{states.count('complete')} complete, {states.count('pruned')} pruned, "
          f"{states.count('failed')} failed; budget stopped: {result.budget_stopped}; "
          f"confirmed in full: {result.confirmed or 'none'}")
    print("rank trial state     screen      scr. surv     full gate   full surv     return "
          "train_s screen_s valid_s trial_s  settings")
    for rank, r in enumerate(result.results, 1):
        def gate(passed, failed, checks):
            return "-" if checks is None else ("passed" if passed else f"FAILED {failed}/{checks}")

        def surv(agent, rule):
            return "-" if agent is None else f"{100 * agent:.0f} % vs {100 * (rule or 0):.0f} %"

        ret = "-" if r.mean_return is None else f"{r.mean_return:.4g}"
        values = ", ".join(f"{k.removeprefix('train.')}={v}" for k, v in r.values.items())
        train_s = _stage_s(r.run_dir, "train") if r.run_dir else None
        print(f"{rank:4d} {r.number:5d} {r.state:9s} "
              f"{gate(r.screen_passed, r.screen_failed, r.screen_checks):11s} "
              f"{surv(r.screen_agent, r.screen_rule):13s} "
              f"{gate(r.gate_passed, r.failed_checks, r.checks):11s} "
              f"{surv(r.agent_survival, r.rule_survival):13s} {ret:8s} {_fmt(train_s):>7s} "
              f"{_fmt(r.screen_s):>8s} {_fmt(r.validate_s):>7s} {r.wall_s:7.0f}  {values}")
    best = result.best
    verdict = ("PASSES the full gate" if best.gate_passed else "full gate FAILED"
               if best.checks is not None else "not validated in full (no screen passed)")
    print(f"\nbest: trial {best.number}: {verdict}")
    print(f"override file {result.override_file}:\n{result.override_file.read_text()}")
    for r in sorted(result.results, key=lambda r: r.number):  # the warm start: cloned or reused
        ws = Path(r.run_dir) / "train" / "checkpoints" / "seed-0" / "warm_start.json"
        if ws.is_file():
            w = json.loads(ws.read_text(encoding="utf-8"))
            how = f"reused {w['reused_from']}" if "reused_from" in w else "cloned"
            print(f"trial {r.number}: warm start {how}; the clone took collect {w['collect_s']} s "
                  f"+ fit {w['fit_s']} s; train stage {_fmt(_stage_s(r.run_dir, 'train'))} s")


if __name__ == "__main__":
    main()
