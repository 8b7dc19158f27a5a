"""The robustness table for one agent: survival, failures by cause and action shares of the
agent and the baselines on native fast, native high, Basilisk and the randomised twin.

    .venv/bin/python benchmarks/robustness.py [--policy TRAIN_DIR] [--mission missions/lime.yaml]
        [--fast-days 182.5] [--fast-episodes 20] [--high-days 182.5] [--high-episodes 2]
        [--basilisk-days 1] [--basilisk-episodes 3] [--skip ENGINE ...]

The survival flights of the validate stage (:func:`pipeline.validation.survival.
survival_comparison`, the same seeds on every flight), without its input-space checks; each
flight prints its wall time, simulated copy-seconds per wall second, then the table as
``report.md`` draws it. Defaults: lime's agent in ``tests/data/lime_agent``, six months on
native fast and native high, one day on Basilisk (its speed; figures in docs/validation.md). A
flight stops when every copy has failed, so a flight where all fail early costs little.
``pipeline validate MISSION --robustness`` runs the same flights inside the whole validate
stage. The agent flies as its numpy actor
(:meth:`pipeline.training.trained.TrainedPolicy.numpy_mlp`, the flight bundle's arithmetic).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

DAY = 86400.0


class _Ticker:
    """Progress lines every ``every`` steps, with the flight's rate and an estimate to finish."""

    def __init__(self, every: int = 2000):
        self.every = every

    def task(self, name, total):
        ticker = self

        class _Task:
            def __init__(self):
                self.n, self.t0 = 0, time.perf_counter()

            def advance(self, k: int = 1):
                self.n += k
                if self.n % ticker.every == 0:
                    dt = time.perf_counter() - self.t0
                    eta = dt / self.n * (total - self.n)
                    print(f"  {self.n}/{total} steps, {dt:.0f} s, ~{eta:.0f} s to go", flush=True)

            def done(self):
                pass

        return _Task()

    def log(self, message):
        print(message, flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mission", default=str(ROOT / "missions" / "lime.yaml"))
    ap.add_argument("--policy", default=str(ROOT / "tests" / "data" / "lime_agent"))
    ap.add_argument("--fast-days", type=float, default=182.5)
    ap.add_argument("--fast-episodes", type=int, default=20)
    ap.add_argument("--high-days", type=float, default=182.5)
    ap.add_argument("--high-episodes", type=int, default=2)
    ap.add_argument("--basilisk-days", type=float, default=1.0)
    ap.add_argument("--basilisk-episodes", type=int, default=3)
    ap.add_argument("--skip", nargs="*", default=[], help="flights to leave out")
    ap.add_argument("overrides", nargs="*", help="mission overrides")
    args = ap.parse_args()

    from pipeline.training.trained import load_trained
    from pipeline.validation import report
    from pipeline.validation.survival import RANDOMISED, survival_comparison
    from schemas.loader import load_mission
    from schemas.validate_settings import EngineSurvival

    mission = load_mission(args.mission, args.overrides)
    policy = load_trained(args.policy)
    # Shortest first, so a cut-short run still prints whole flights.
    plan = {
        "basilisk": (args.basilisk_episodes, args.basilisk_days),
        "native_high": (args.high_episodes, args.high_days),
        "native_fast": (args.fast_episodes, args.fast_days),
        RANDOMISED: (args.fast_episodes, args.fast_days),
    }
    settings = mission.validate_settings.model_copy(update={
        "engine_survival": {
            k: EngineSurvival(episodes=e, duration=f"{d} day") for k, (e, d) in plan.items()
        },
    })
    # The numpy actor (what the flight bundle flies): torch's threads crawl on a shared machine.
    probs = policy.numpy_mlp().probs
    print(f"agent {policy.path} on {mission.name} (numpy actor)", flush=True)
    out = {"survival": {}}
    for flight, (episodes, days) in plan.items():
        if flight in args.skip:
            continue
        print(f"{flight}: {episodes} episodes x {days:g} days x 5 policies", flush=True)
        t0 = time.perf_counter()
        res = survival_comparison(mission, probs, settings, flight, _Ticker())
        dt = time.perf_counter() - t0
        out["survival"][flight] = res
        if "skipped" in res:
            print(f"  skipped: {res['skipped']}", flush=True)
            continue
        copies = episodes * len(res["policies"])
        print(f"  {dt:.0f} s wall, {copies * days * DAY / dt:,.0f} simulated copy-s per wall s",
              flush=True)
        for name, p in res["policies"].items():
            print(f"  {name}: survival {p['survival_rate']:.2f}, failures {p['failures']}",
                  flush=True)
        print("\n".join(report.robustness_markdown(report.robustness(out))), flush=True)


if __name__ == "__main__":
    main()
