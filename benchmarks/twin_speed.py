"""Speed of the twin: one env over a six-month episode, and the 256-env batched vector env.

Prints: microseconds per step and wall seconds per six-month episode for one env under the
rule-based policy; simulated seconds per wall second of the 256-env vector env; reset time;
memory per env beyond the process baseline. Both fidelities unless ``--fast-only``. Both run
compiled (twin/engines/fast_kernel.py, twin/engines/high_kernel.py) when numba is installed;
``--numpy`` adds the same rows for the numpy paths, side by side. The first step's time (numba's
compile, or its cache load) is printed apart and left out of the per-step figures.

Unless ``--fast-only``, the high fidelity and the Basilisk engine (``twin.engine=basilisk``, its
1 s step) then fly the same mission one env each under the rule-based policy for
``--side-steps`` steps (100 by default), in this run, and the ratio of their rates is printed.

    .venv/bin/python benchmarks/twin_speed.py [missions/lime.yaml] [--fast-only] [--steps N]
        [--numpy] [--side-steps N]
"""

from __future__ import annotations

import argparse
import time
import tracemalloc

import numpy as np

import twin
from schemas.loader import load_mission
from twin.baselines import rule_based_policy
from twin.engines import fast_kernel


def single_episode(mission, max_steps: int | None, kernel: bool) -> tuple[float, int, float, float]:
    """Wall time of one rule-based episode (or its first ``max_steps`` steps), its steps and
    simulated seconds, and the wall time of a first step taken before it."""
    env = twin.make_env(mission)
    core = env.unwrapped.core  # the rule reads the true state straight from the engine
    core.engine.use_kernel &= kernel
    policy = rule_based_policy(mission)
    env.reset(seed=0)
    start = time.perf_counter()
    env.step(0)
    first = time.perf_counter() - start
    env.reset(seed=0)
    steps = 0
    start = time.perf_counter()
    while True:
        a = int(policy.act_batch(core.engine.state, core.plant)[0])
        _, _, term, trunc, info = env.step(a)
        steps += 1
        if term or trunc or (max_steps and steps >= max_steps):
            break
    wall = time.perf_counter() - start
    return wall, steps, float(info["sim_time_s"]), first


def vec_rate(mission, n_envs: int, steps: int, kernel: bool) -> tuple[float, float]:
    """(simulated s per wall s, ms per batched step) of the vector env, random 80 % drift."""
    venv = twin.make_vec_env(mission, n_envs, seed=0)
    venv.core.engine.use_kernel &= kernel
    venv.reset()
    rng = np.random.default_rng(0)
    n_actions = len(mission.actions)
    venv.step(np.zeros(n_envs, dtype=int))
    start = time.perf_counter()
    for _ in range(steps):
        a = np.where(rng.random(n_envs) < 0.8, 0, rng.integers(1, n_actions, n_envs))
        venv.step(a)
    wall = (time.perf_counter() - start) / steps
    return n_envs * float(mission.episode.decision_interval) / wall, wall * 1e3


def memory_per_env(mission, n_envs: int) -> float:
    """[bytes] Python-heap growth per env of building and stepping a vector env."""
    tracemalloc.start()
    base = tracemalloc.take_snapshot()
    venv = twin.make_vec_env(mission, n_envs, seed=0)
    venv.reset()
    venv.step(np.zeros(n_envs, dtype=int))
    after = tracemalloc.take_snapshot()
    tracemalloc.stop()
    grown = sum(s.size_diff for s in after.compare_to(base, "filename"))
    del venv
    return grown / n_envs


def side_by_side(path: str, steps: int) -> None:
    """The high fidelity against the Basilisk engine on the same mission, one env each, the
    rule-based policy, ``steps`` steps; an episode that ends is reset from the next seed (the
    reset, a new Basilisk simulation, is left out of the time)."""
    try:
        import Basilisk  # noqa: F401
    except ImportError:
        print("[high vs basilisk] skipped: the basilisk extra is not installed")
        return
    rates = {}
    for name, overrides in (("native high", ["twin.fidelity=high"]),
                            ("basilisk", ["twin.engine=basilisk"])):
        mission = load_mission(path, overrides)
        env = twin.make_env(mission)
        core = env.unwrapped.core
        policy = rule_based_policy(mission)
        env.reset(seed=0)
        env.step(0)  # the compile or cache load
        env.reset(seed=0)
        wall, ends = 0.0, 0
        for _ in range(steps):
            start = time.perf_counter()
            a = int(policy.act_batch(core.engine.state, core.plant)[0])
            _, _, term, trunc, _ = env.step(a)
            wall += time.perf_counter() - start
            if term or trunc:
                ends += 1
                env.reset(seed=ends)
        sim = steps * float(mission.episode.decision_interval)
        rates[name] = sim / wall
        print(f"[high vs basilisk] {name}: {steps} steps ({sim / 3600:.1f} h, {ends} episodes "
              f"ended) in {wall:.2f} s = {sim / wall:,.0f} sim s per wall s")
        if name == "native high":  # the engine alone, without the env's per-step work
            env.reset(seed=0)
            start = time.perf_counter()
            for _ in range(steps):
                a = policy.act_batch(core.engine.state, core.plant)
                if core.engine.advance(a).failure[0]:
                    core.reset(np.array([0]))
            engine = time.perf_counter() - start
            print(f"[high vs basilisk] native high, engine alone (advance): "
                  f"{sim / engine:,.0f} sim s per wall s")
    print(f"[high vs basilisk] native high / basilisk: "
          f"{rates['native high'] / rates['basilisk']:.1f}x")


def reset_time(mission) -> float:
    env = twin.make_env(mission)
    start = time.perf_counter()
    for i in range(200):
        env.reset(seed=i)
    return (time.perf_counter() - start) / 200


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("mission", nargs="?", default="missions/lime.yaml")
    ap.add_argument("--fast-only", action="store_true")
    ap.add_argument("--steps", type=int, default=0, help="cut the single episode (0 = full)")
    ap.add_argument("--numpy", action="store_true", help="also time the numpy paths")
    ap.add_argument("--side-steps", type=int, default=100,
                    help="steps of the high fidelity vs Basilisk comparison")
    args = ap.parse_args()
    runs = [("fast", True)] + ([("fast", False)] if args.numpy else [])
    if not args.fast_only:
        runs += [("high", True)] + ([("high", False)] if args.numpy else [])
    for fidelity, kernel in runs:
        mission = load_mission(args.mission, [f"twin.fidelity={fidelity}"])
        budget = args.steps or (None if fidelity == "fast" else 300)
        wall, steps, sim, first = single_episode(mission, budget, kernel)
        path = f"{fidelity}, numpy" if not kernel else (
            f"{fidelity}, compiled" if fast_kernel.available() else f"{fidelity}, numpy (no numba)")
        per_step = wall / steps
        six_months = per_step * float(mission.episode.duration) / float(
            mission.episode.decision_interval
        )
        print(f"[{path}] one env, rule-based: {steps} steps ({sim / 86400:.1f} days) in "
              f"{wall:.2f} s = {per_step * 1e6:.0f} us/step -> six months in {six_months:.1f} s "
              f"({sim / wall:,.0f} sim s per wall s); first step {first * 1e3:.0f} ms")
        vsteps = 40 if fidelity == "fast" else (3 if kernel else 1)
        rate, ms = vec_rate(mission, 256, vsteps, kernel)
        print(f"[{path}] vec env 256: {ms:.1f} ms per batched step = {rate:,.0f} sim s per "
              "wall s")
    if not args.fast_only:
        side_by_side(args.mission, args.side_steps)
    mission = load_mission(args.mission)
    print(f"reset: {reset_time(mission) * 1e6:.0f} us; memory per env (256-env vec env): "
          f"{memory_per_env(mission, 256) / 1e3:.1f} kB")


if __name__ == "__main__":
    main()
