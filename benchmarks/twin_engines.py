"""Engine against engine: the same mission, start and action sequence on the native twin and on
Basilisk, step by step, with the error of each quantity (Basilisk taken as the reference).

Both engines start from the same seeded draw (the Basilisk engine draws through the native one),
then hold the same actions: a block of charge, a block of desaturate, a block of drift, repeated.
Prints, per mission and native fidelity: max and final error of battery charge fraction, largest
wheel speed fraction, attitude (principal angle), position, and eclipse-flag mismatches; then the
simulated seconds per wall second of each engine, measured side by side in this run.

    .venv/bin/python benchmarks/twin_engines.py [missions/lime.yaml missions/reference_3u.yaml]
        [--steps 60] [--block 10] [--seed 0]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from schemas.loader import load_mission
from twin.engines import make_engine
from twin.physics.attitude import dcm_error_axis_angle


def rollout(mission, actions: np.ndarray, seed: int):
    engine = make_engine(mission, 1, float(mission.episode.duration))
    engine.reset(np.array([0]), [np.random.default_rng(seed)])
    rows = []
    t0 = time.perf_counter()
    for a in actions:
        engine.advance(np.array([a]))
        s = engine.state
        rows.append((s.charge_J[0] / mission.battery.capacity,
                     s.wheel_speeds[0] / np.array([w.max_speed for w in mission.reaction_wheels]),
                     s.BN[0].copy(), s.r_N[0].copy(), s.sunlit[0] < 0.5))
    return rows, time.perf_counter() - t0


def compare(path: str, steps: int, block: int, seed: int) -> None:
    base = load_mission(path)
    kinds = [a.kind for a in base.actions]
    order = [kinds.index(k) for k in ("charge", "desaturate", "drift") if k in kinds]
    actions = np.array([order[(k // block) % len(order)] for k in range(steps)])
    ref, wall_b = rollout(load_mission(path, ["twin.engine=basilisk"]), actions, seed)
    simulated = steps * float(base.episode.decision_interval)
    print(f"\n{base.name}: {steps} steps of {base.episode.decision_interval:.0f} s, blocks of "
          f"{block} (charge, desaturate, drift), seed {seed}")
    print(f"{'native fidelity':>16} {'battery frac':>14} {'max wheel frac':>15} "
          f"{'attitude deg':>13} {'position km':>12} {'eclipse miss':>12}  (max / final)")
    for fidelity in ("fast", "high"):
        rows, wall_n = rollout(load_mission(path, [f"twin.fidelity={fidelity}"]), actions, seed)
        bat = np.array([abs(a[0] - b[0]) for a, b in zip(rows, ref, strict=True)])
        whl = np.array([abs(np.max(np.abs(a[1])) - np.max(np.abs(b[1])))
                        for a, b in zip(rows, ref, strict=True)])
        att = np.array([np.degrees(dcm_error_axis_angle(a[2] @ b[2].T)[1])
                        for a, b in zip(rows, ref, strict=True)])
        pos = np.array([np.linalg.norm(a[3] - b[3]) / 1e3 for a, b in zip(rows, ref, strict=True)])
        ecl = int(sum(a[4] != b[4] for a, b in zip(rows, ref, strict=True)))
        print(f"{fidelity:>16} {bat.max():7.4f}/{bat[-1]:6.4f} {whl.max():8.4f}/{whl[-1]:6.4f} "
              f"{att.max():6.1f}/{att[-1]:5.1f} {pos.max():6.2f}/{pos[-1]:5.2f} {ecl:>12d}")
        print(f"{'':>16} speed: native-{fidelity} {simulated / wall_n:,.0f} sim s per wall s, "
              f"basilisk {simulated / wall_b:,.0f} (ratio {wall_b / wall_n:.1f}x)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("missions", nargs="*",
                        default=["missions/lime.yaml", "missions/reference_3u.yaml"])
    parser.add_argument("--steps", type=int, default=60)
    parser.add_argument("--block", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    for path in args.missions:
        compare(path, args.steps, args.block, args.seed)


if __name__ == "__main__":
    main()
