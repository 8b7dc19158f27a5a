"""Fidelity of the twin against the Basilisk (BSK-RL) reference traces of a 3U CubeSat.

Runs ``missions/reference_3u.yaml`` from the traces' initial state under each trace's action and
prints, per quantity, the mean and max error: battery charge fraction, wheel speed fraction,
Sun-pointing settling time, eclipse entry/exit times, and the magnetorquer dumping (wheel
momentum). Both fidelities unless ``--fast-only``.

    .venv/bin/python benchmarks/twin_fidelity.py [--fast-only] [--reference DIR]
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import numpy as np

import twin
from schemas.loader import load_mission
from twin.state import SatState

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_REF = ROOT.parent / "shared" / "reference" / "basilisk"
TRACES = {
    "charge": "cubesat3u_charge_30_60s.csv",
    "drift": "cubesat3u_drift_30_60s.csv",
    "desaturate": "cubesat3u_mtb_desat_60s.csv",
}
SETTLED_COS = float(np.cos(np.radians(5.0)))


def read_trace(path: Path) -> dict[str, np.ndarray]:
    with path.open() as f:
        rows = list(csv.DictReader(f))
    out = {}
    for key in rows[0]:
        try:
            out[key] = np.array([float(r[key]) for r in rows])
        except ValueError:
            continue
    return out


def run(mission, start: dict, action: str, steps: int) -> dict[str, np.ndarray]:
    """Twin trace from the reference's initial state (row 0 = reset)."""
    env = twin.make_env(mission, seed=0)
    env.unwrapped.set_state(
        SatState(
            sim_time_s=0.0,
            epoch=mission.orbit.epoch_utc,
            r_BN_N=np.array(start["r_BN_N_m"]),
            v_BN_N=np.array(start["v_BN_N_m_s"]),
            sigma_BN=np.array(start["sigma_BN"]),
            omega_BN_B=np.array(start["omega_BN_B"]),
            wheel_speeds=np.array(start["wheel_speeds_rad_s"]),
            battery_charge_J=float(start["battery_charge_Ws"]),
            battery_capacity_J=float(mission.battery.capacity),
            battery_power_W=0.0,
            sun_B=np.zeros(3),
            eclipse=False,
            shadow_factor=1.0,
            B_B=np.zeros(3),
            action=-1,
            BN=np.eye(3),
            wheel_max_speed=np.array([w.max_speed for w in mission.reaction_wheels]),
        )
    )
    a = mission.action_spec.index(action)
    normal = np.array(mission.solar_panels[0].normal_B)
    Js = np.array([w.inertia for w in mission.reaction_wheels])
    rows = []
    for i in range(steps + 1):
        s = env.unwrapped.state
        rows.append(
            (s.battery_charge_fraction, *s.wheel_speed_fraction, s.shadow_factor,
             float(normal @ s.sun_B), np.linalg.norm(Js * s.wheel_speeds) * 1e3,
             *s.r_BN_N)
        )
        if i < steps:
            env.step(a)
    arr = np.array(rows)
    return {"battery": arr[:, 0], "wheels": arr[:, 1:4], "lit": arr[:, 4], "cos": arr[:, 5],
            "h_mNms": arr[:, 6], "r": arr[:, 7:10]}


def crossings(t: np.ndarray, lit: np.ndarray) -> list[tuple[str, float]]:
    """Shadow entry and exit times, linearly interpolated at the 0.5 level."""
    out = []
    for i in range(len(t) - 1):
        a, b = lit[i] - 0.5, lit[i + 1] - 0.5
        if a * b < 0:
            tc = t[i] + (t[i + 1] - t[i]) * a / (a - b)
            out.append(("entry" if a > 0 else "exit", float(tc)))
    return out


def fine_crossings(mission, start: dict, t_end: float) -> list[tuple[str, float]]:
    """The twin's own eclipse entry/exit, from its orbit and Sun at 1 s."""
    from twin.environment import seconds_since_j2000, sun_direction_N, sunlit_cylindrical
    from twin.native import NativeEngine

    eng = NativeEngine(mission, 1, float(mission.episode.duration))
    eng.reset(np.array([0]), [np.random.default_rng(0)])
    t = np.arange(0.0, t_end + 1.0, 1.0)
    r, _ = eng.plant.orbit.state(np.array(eng.state.M0_rad[0]), t)
    sun, _ = sun_direction_N(seconds_since_j2000(mission.orbit.epoch_utc) + t)
    return crossings(t, sunlit_cylindrical(r, sun))


def settling_time(t: np.ndarray, cos: np.ndarray, lit: np.ndarray) -> float:
    """First time after which the panel stays within 5 deg of the Sun while sunlit."""
    ok = (cos >= SETTLED_COS) | (lit < 0.5)
    for i in range(len(t)):
        if ok[i:].all():
            return float(t[i])
    return float("nan")


def stats(err: np.ndarray) -> str:
    err = np.abs(np.asarray(err, dtype=float))
    return f"mean {np.mean(err):.4f}  max {np.max(err):.4f}"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reference", type=Path, default=DEFAULT_REF)
    ap.add_argument("--fast-only", action="store_true")
    args = ap.parse_args()
    params = json.loads((args.reference / "params_cubesat3u.json").read_text())
    start = params["initial_state"]
    for fidelity in ("fast",) if args.fast_only else ("fast", "high"):
        mission = load_mission(ROOT / "missions" / "reference_3u.yaml", [f"twin.fidelity={fidelity}"])
        print(f"== fidelity {fidelity} ==")
        for action, name in TRACES.items():
            ref = read_trace(args.reference / name)
            steps = len(ref["sim_time_s"]) - 1
            tw = run(mission, start, action, steps)
            t = ref["sim_time_s"]
            ref_w = np.stack([ref[f"wheel_frac_{i}"] for i in (1, 2, 3)], axis=1)
            pos_km = np.linalg.norm(
                tw["r"] - np.stack([ref[f"r_N_{c}_m"] for c in "xyz"], axis=1), axis=1) / 1e3
            print(f"[{action}] {steps} steps of 60 s")
            print(f"  battery fraction error      {stats(tw['battery'] - ref['battery_charge_fraction'])}")
            print(f"  wheel speed fraction error  {stats(tw['wheels'] - ref_w)}")
            print(f"  position error [km]         {stats(pos_km)}")
            if action == "charge":
                ref_cos = ref["panel_power_W"] / max(ref["panel_power_W"].max(), 1e-9)
                ts_ref = settling_time(t, ref_cos, ref["shadow_factor"])
                ts_tw = settling_time(t, tw["cos"], tw["lit"])
                print(f"  Sun-pointing settling (5 deg): reference {ts_ref:.0f} s, twin {ts_tw:.0f} s "
                      f"(60 s samples)")
            if action == "desaturate":
                h_ref = ref["h_wheels_norm_mNms"]
                print(f"  wheel momentum |h| error [mNms] {stats(tw['h_mNms'] - h_ref)}")
                n8 = 8
                rate_ref = (h_ref[0] - h_ref[n8]) / (t[n8] / 60.0)
                rate_tw = (tw["h_mNms"][0] - tw["h_mNms"][n8]) / (t[n8] / 60.0)
                print(f"  dumping rate over the first {n8} min: reference {rate_ref:.3f}, "
                      f"twin {rate_tw:.3f} mNms/min")
                ref_x = crossings(t, ref["shadow_factor"])
                tw_x = fine_crossings(mission, start, float(t[-1]))
                pairs = []
                for kind, tc in ref_x:
                    same = [x for k, x in tw_x if k == kind]
                    if same:
                        near = min(same, key=lambda x, tc=tc: abs(x - tc))
                        pairs.append((kind, tc, near))
                for kind, tc, near in pairs:
                    print(f"  eclipse {kind}: reference {tc:7.0f} s (interpolated from 60 s samples), "
                          f"twin {near:7.0f} s, error {near - tc:+5.0f} s")
            if action == "drift":
                print("  (drift: no wheel torque in the twin; Basilisk keeps the last command, which "
                      "is zero after reset, so this trace is a fair comparison)")


if __name__ == "__main__":
    main()
