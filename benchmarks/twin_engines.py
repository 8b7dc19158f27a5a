"""Engine against engine: the same mission, start and action sequence on the native twin and on
Basilisk, step by step, with the error of each quantity (Basilisk taken as the reference).

Both engines start from the same seeded draw (the Basilisk engine draws through the native one),
then hold the same actions: a block of charge, a block of desaturate, a block of drift, repeated.
Prints, per mission and native fidelity: max and final error of battery charge fraction, largest
wheel speed fraction, attitude (principal angle), position, and eclipse-flag mismatches; then the
simulated seconds per wall second of each engine, measured side by side in this run.

Then the orbit alone (``--orbit-hours``, default one day; 0 skips it), for every mission given
and sixu: the native orbit (both fidelities share it) against Basilisk's point mass + J2
integration from the same start at the file's phase, every 1 s tick: position error after 1 h
and its maximum, and the eclipse entries and exits matched one to one (native: cylindrical
shadow at 1 s; Basilisk: its conical shadow's factor crossing 0.5), largest timing difference.
For a TLE mission, both against SGP4 itself (every 60 s).

    .venv/bin/python benchmarks/twin_engines.py [missions/lime.yaml missions/reference_3u.yaml]
        [--steps 60] [--block 10] [--seed 0] [--orbit-hours 24] [--orbit-only]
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


def _events(flag: np.ndarray, t: np.ndarray) -> list[tuple[bool, float]]:
    """(entering shadow?, time [s]) of every change of ``flag`` (True in shadow)."""
    k = np.flatnonzero(flag[1:] != flag[:-1]) + 1
    return [(bool(flag[j]), float(t[j])) for j in k]


def orbit_rows(path: str, hours: float) -> None:
    """Native orbit vs Basilisk (and SGP4 for a TLE) over ``hours`` (see the module docstring)."""
    from datetime import timedelta

    from twin.engines.basilisk.sim import BasiliskSim, InitialState
    from twin.engines.native import NativeEngine
    from twin.physics.environment import seconds_since_j2000, sun_direction_N, sunlit_cylindrical
    from twin.physics.tle import sgp4_positions

    mission = load_mission(path, ["episode.initial.random_orbit_phase=false"])
    native = NativeEngine(mission, 1, float(mission.episode.duration))
    native.reset(np.array([0]), [np.random.default_rng(0)])
    s = native.state
    epoch = mission.orbit.epoch_utc + timedelta(seconds=float(s.start_offset_s[0]))
    init = InitialState(epoch=epoch, r_BN_N=s.r_N[0].copy(), v_BN_N=s.v_N[0].copy(),
                        sigma_BN=np.zeros(3), omega_BN_B=np.zeros(3),
                        wheel_speeds=s.wheel_speeds[0].copy(),
                        battery_charge_J=float(s.charge_J[0]))
    sim = BasiliskSim(mission, init, disturbances=False)
    sim.apply(0)
    t0 = time.perf_counter()
    interval = sim.run(hours * 3600.0)
    wall = time.perf_counter() - t0
    t = interval.t_s
    t_orb = s.start_offset_s[0] + t
    r, _ = native.plant.orbit.state(np.full_like(t_orb, s.M0_rad[0]), t_orb)
    err = np.linalg.norm(r - interval.r_BN_N, axis=1) / 1e3
    sun, _ = sun_direction_N(native.epoch_j2000_s + t_orb)
    ev_n = _events(sunlit_cylindrical(r, sun) < 0.5, t)
    ev_b = _events(interval.shadow_factor < 0.5, t)
    worst = max((min(abs(tn - tb) for eb, tb in ev_b if eb == en) for en, tn in ev_n),
                default=float("nan"))
    hour = int(np.searchsorted(t, 3600.0))
    print(f"{mission.name:>14} ({mission.orbit.element_kind:>10}): position native vs basilisk "
          f"{err[min(hour, len(err) - 1)]:6.3f} km after 1 h, max {err.max():6.3f} km over "
          f"{hours:g} h; eclipse events {len(ev_n)} native / {len(ev_b)} basilisk, worst "
          f"{worst:4.1f} s  (basilisk {hours * 3600 / wall:,.0f} sim s per wall s)")
    if mission.orbit.tle is not None:
        k = np.arange(0, len(t), 60)
        since = (epoch - mission.orbit.epoch_utc).total_seconds() + t[k]
        ref = sgp4_positions(mission.orbit.tle, since)
        e_n = np.linalg.norm(r[k] - ref, axis=1) / 1e3
        e_b = np.linalg.norm(interval.r_BN_N[k] - ref, axis=1) / 1e3
        print(f"{'':>14} against SGP4 itself: native max {e_n.max():6.3f} km (final "
              f"{e_n[-1]:6.3f}), basilisk max {e_b.max():6.3f} km (final {e_b[-1]:6.3f}); "
              f"start {e_n[0] * 1e3:.2f} m; epoch J2000 + "
              f"{seconds_since_j2000(epoch) / 86400:.2f} d")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("missions", nargs="*",
                        default=["missions/lime.yaml", "missions/reference_3u.yaml"])
    parser.add_argument("--steps", type=int, default=60)
    parser.add_argument("--block", type=int, default=10)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--orbit-hours", type=float, default=24.0)
    parser.add_argument("--orbit-only", action="store_true")
    args = parser.parse_args()
    if not args.orbit_only:
        for path in args.missions:
            compare(path, args.steps, args.block, args.seed)
    if args.orbit_hours > 0:
        print(f"\norbit: the same start at the file's phase, drift, {args.orbit_hours:g} h")
        for path in dict.fromkeys([*args.missions, "missions/sixu.yaml"]):
            orbit_rows(path, args.orbit_hours)


if __name__ == "__main__":
    main()
