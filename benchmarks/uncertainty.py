"""Randomised physics: what it costs the twin, and what the example section does to lime.

Prints, for lime on the compiled fast fidelity (64 copies, random actions):

* env steps per wall second with no section, and with ``missions/base/uncertainty.yaml``
  (every entry drawn, sensor errors on the observation);
* the rule-based policy's survival over ten 10-day episodes (seeds 0-9) on the declared craft
  and under the example section with both faults made certain (``probability: 1``), with the
  failures by kind.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/uncertainty.py
"""

from __future__ import annotations

import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _uncertain_lime(extra: list[str]):
    from schemas.loader import load_mission

    tmp = Path(tempfile.mkdtemp())
    shutil.copytree(ROOT / "missions" / "base", tmp / "base")
    text = (ROOT / "missions" / "lime.yaml").read_text()
    text = text.replace("  - base/cubesat@_here_\n",
                        "  - base/cubesat@_here_\n  - base/uncertainty@_here_\n")
    (tmp / "lime.yaml").write_text(text)
    return load_mission(tmp / "lime.yaml", extra)


def steps_per_second(mission, n: int = 64, steps: int = 300) -> float:
    from twin.core import TwinCore

    core = TwinCore(mission, n, float(mission.episode.duration))
    for i in range(n):
        core.seed(i, i)
    core.reset(np.arange(n))
    rng = np.random.default_rng(0)
    actions = rng.integers(len(mission.actions), size=(steps, n))
    core.step(actions[0])  # compile
    start = time.perf_counter()
    for a in actions[1:]:
        b = core.step(a)
        done = np.flatnonzero(b.terminated | b.truncated)
        if len(done):
            core.reset(done)
    return (steps - 1) * n / (time.perf_counter() - start)


def survival(mission, episodes: int = 10, days: float = 10.0):
    from twin.baselines import evaluate, rule_based_policy

    return evaluate(mission, rule_based_policy(mission), episodes, seed=0,
                    duration_s=days * 86400.0)


def main() -> None:
    from schemas.loader import load_mission

    lime = load_mission(ROOT / "missions" / "lime.yaml")
    uncertain = _uncertain_lime([])
    faulty = _uncertain_lime(["uncertainty.faults.wheel_stops.probability=1.0",
                              "uncertainty.faults.rod_fails.probability=1.0"])
    print("lime, compiled fast fidelity, 64 copies, random actions")
    print(f"  no uncertainty:        {steps_per_second(lime):9.0f} env steps/s")
    print(f"  base/uncertainty.yaml: {steps_per_second(uncertain):9.0f} env steps/s")
    print("rule-based policy, ten 10-day episodes (seeds 0-9): survivors, failures")
    for label, mission in (("declared craft", lime), ("base/uncertainty.yaml", uncertain),
                           ("... with both faults certain", faulty)):
        result = survival(mission)
        failures = {k: v for k, v in result.failures.items() if v}
        print(f"  {label:30s} {result.survival_rate * 10:.0f}/10  {failures}")


if __name__ == "__main__":
    main()
