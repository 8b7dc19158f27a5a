"""Fidelity of the twin against the Basilisk (BSK-RL) reference traces of a 3U CubeSat.

Runs ``missions/reference_3u.yaml`` from the traces' initial state under each trace's action and
prints, per quantity, the mean and max error: battery charge fraction, wheel speed fraction,
Sun-pointing settling time, eclipse entry/exit times, and the magnetorquer dumping (wheel
momentum and its rate). Both fidelities unless ``--fast-only``.

The traces are sampled every 60 s, so their eclipse flags place an entry or exit only within a
minute. The reference times printed are those of the trace's own orbit: positions and velocities
interpolated to 1 s (cubic Hermite between samples), the Sun from the twin's almanac, and a
conical shadow with penumbra as Basilisk's eclipse module has it (checked against the trace's
penumbra samples), crossing half light.

``--trace-field`` runs the high fidelity's magnetorquers in the traces' field, BSK-RL's centred
dipole (Basilisk's ``simSetPlanetEnvironment.centeredDipoleMagField``), instead of the twin's
IGRF-13 dipole, to show how much of the dumping error is that difference (on purpose: the twin
keeps the current field).

    .venv/bin/python benchmarks/twin_fidelity.py [--fast-only] [--trace-field] [--reference DIR]
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import json
from pathlib import Path

import numpy as np

import twin
from schemas.loader import load_mission
from twin.state import SatState

ROOT = Path(__file__).resolve().parents[1]
#: The Basilisk (BSK-RL) reference traces shipped with the tests (see its README.md).
DEFAULT_REF = ROOT / "tests" / "data" / "basilisk"
TRACES = {
    "charge": "cubesat3u_charge_30_60s.csv",
    "drift": "cubesat3u_drift_30_60s.csv",
    "desaturate": "cubesat3u_mtb_desat_60s.csv",
}
SETTLED_COS = float(np.cos(np.radians(5.0)))
#: [m] Sun and Earth radii of Basilisk's eclipse module (astroConstants REQ_SUN, REQ_EARTH).
R_SUN_M, R_EARTH_M = 695000.0e3, 6378.1366e3
#: [T], [m] BSK-RL's centred dipole: simSetPlanetEnvironment.centeredDipoleMagField("earth").
TRACE_DIPOLE = {"g10": -30926.0e-9, "g11": -2318.0e-9, "h11": 5817.0e-9, "radius_m": 6371.2e3}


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
    from twin.engines.native import NativeEngine
    from twin.physics.environment import seconds_since_j2000, sun_direction_N, sunlit_cylindrical

    eng = NativeEngine(mission, 1, float(mission.episode.duration))
    eng.reset(np.array([0]), [np.random.default_rng(0)])
    t = np.arange(0.0, t_end + 1.0, 1.0)
    r, _ = eng.plant.orbit.state(np.array(eng.state.M0_rad[0]), t)
    sun, _ = sun_direction_N(seconds_since_j2000(mission.orbit.epoch_utc) + t)
    return crossings(t, sunlit_cylindrical(r, sun))


def hermite(t: np.ndarray, r: np.ndarray, v: np.ndarray, tq: np.ndarray) -> np.ndarray:
    """Positions at ``tq`` from samples of position and velocity (cubic Hermite per interval)."""
    i = np.clip(np.searchsorted(t, tq, side="right") - 1, 0, len(t) - 2)
    h = (t[i + 1] - t[i])[:, None]
    x = (tq - t[i])[:, None] / h
    h00, h10 = 2 * x**3 - 3 * x**2 + 1, x**3 - 2 * x**2 + x
    h01, h11 = -2 * x**3 + 3 * x**2, x**3 - x**2
    return h00 * r[i] + h10 * h * v[i] + h01 * r[i + 1] + h11 * h * v[i + 1]


def conical_shadow(r_N: np.ndarray, sun_N: np.ndarray, sun_dist_m: np.ndarray) -> np.ndarray:
    """Fraction of the Sun's disk seen past the Earth (1 lit, 0 umbra), as Basilisk's eclipse."""
    to_sun = sun_N * sun_dist_m[..., None] - r_N
    d_sun = np.linalg.norm(to_sun, axis=-1)
    d_earth = np.linalg.norm(r_N, axis=-1)
    a = np.arcsin(R_SUN_M / d_sun)  # apparent radii
    b = np.arcsin(R_EARTH_M / d_earth)
    c = np.arccos(np.clip(np.sum(to_sun * -r_N, axis=-1) / (d_sun * d_earth), -1.0, 1.0))
    x = (c * c + a * a - b * b) / (2.0 * np.maximum(c, 1e-300))
    y = np.sqrt(np.maximum(a * a - x * x, 0.0))
    overlap = (a * a * np.arccos(np.clip(x / a, -1.0, 1.0))
               + b * b * np.arccos(np.clip((c - x) / b, -1.0, 1.0)) - c * y)
    full = c <= b - a
    frac = np.where(c >= a + b, 0.0, np.where(full, 1.0, overlap / (np.pi * a * a)))
    return 1.0 - frac


def reference_crossings(mission, ref: dict[str, np.ndarray]) -> tuple[list, float]:
    """The trace orbit's shadow entry/exit at 1 s (see the module docstring), and how far in
    time [s] that shadow model is from the trace's own penumbra samples (the largest offset)."""
    from twin.physics.environment import seconds_since_j2000, sun_direction_N

    t = ref["sim_time_s"]
    r = np.stack([ref[f"r_N_{c}_m"] for c in "xyz"], axis=1)
    v = np.stack([ref[f"v_N_{c}_m_s"] for c in "xyz"], axis=1)
    t0 = seconds_since_j2000(mission.orbit.epoch_utc)

    def shadow(tq):
        sun, dist = sun_direction_N(t0 + tq)
        return conical_shadow(hermite(t, r, v, tq), sun, dist)

    tq = np.arange(0.0, t[-1] + 0.5, 1.0)
    offsets = []
    for i in np.flatnonzero((ref["shadow_factor"] > 0.0) & (ref["shadow_factor"] < 1.0)):
        near = t[i] + np.arange(-30.0, 30.05, 0.1)
        f = shadow(near) - ref["shadow_factor"][i]
        cross = np.flatnonzero(np.sign(f[:-1]) != np.sign(f[1:]))
        if cross.size:
            offsets.append(float(np.min(np.abs(near[cross] - t[i]))))
    return crossings(tq, shadow(tq)), max(offsets) if offsets else float("nan")


@contextlib.contextmanager
def trace_field(enabled: bool):
    """While enabled, the high fidelity's magnetorquers see BSK-RL's centred dipole."""
    if not enabled:
        yield
        return
    import twin.engines.high_fidelity as hf
    from twin.physics.environment import gmst_rad

    def field(r_N, t_j2000_s):
        th = gmst_rad(t_j2000_s)
        c, s = np.cos(th), np.sin(th)
        g10, g11, h11 = TRACE_DIPOLE["g10"], TRACE_DIPOLE["g11"], TRACE_DIPOLE["h11"]
        m = np.stack((c * g11 - s * h11, s * g11 + c * h11, np.full_like(c, g10)), axis=-1)
        rn = np.linalg.norm(r_N, axis=-1, keepdims=True)
        r_hat = r_N / rn
        k = (TRACE_DIPOLE["radius_m"] / rn) ** 3
        return k * (3.0 * np.sum(m * r_hat, axis=-1, keepdims=True) * r_hat - m)

    saved = hf.magnetic_field_N
    hf.magnetic_field_N = field
    try:
        yield
    finally:
        hf.magnetic_field_N = saved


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
    ap.add_argument("--trace-field", action="store_true",
                    help="high fidelity's magnetorquers in BSK-RL's centred dipole")
    args = ap.parse_args()
    params = json.loads((args.reference / "params_cubesat3u.json").read_text())
    start = params["initial_state"]
    for fidelity in ("fast",) if args.fast_only else ("fast", "high"):
        mission = load_mission(ROOT / "missions" / "reference_3u.yaml", [f"twin.fidelity={fidelity}"])
        field_note = " (magnetorquers in the traces' centred dipole)" if (
            args.trace_field and fidelity == "high") else ""
        print(f"== fidelity {fidelity}{field_note} ==")
        for action, name in TRACES.items():
            ref = read_trace(args.reference / name)
            steps = len(ref["sim_time_s"]) - 1
            with trace_field(args.trace_field and fidelity == "high"):
                tw = run(mission, start, action, steps)
            t = ref["sim_time_s"]
            ref_w = np.stack([ref[f"wheel_frac_{i}"] for i in (1, 2, 3)], axis=1)
            pos_km = np.linalg.norm(
                tw["r"] - np.stack([ref[f"r_N_{c}_m"] for c in "xyz"], axis=1), axis=1) / 1e3
            print(f"[{action}] {steps} steps of 60 s")
            print(f"  battery fraction error      {stats(tw['battery'] - ref['battery_charge_fraction'])}")
            print(f"  wheel speed fraction error  {stats(tw['wheels'] - ref_w)}")
            print(f"  position error [km]         {stats(pos_km)}")
            if action in ("charge", "desaturate"):
                ref_cos = ref["panel_power_W"] / max(ref["panel_power_W"].max(), 1e-9)
                ts_ref = settling_time(t, ref_cos, ref["shadow_factor"])
                ts_tw = settling_time(t, tw["cos"], tw["lit"])
                print(f"  Sun-pointing settling (5 deg): reference {ts_ref:.0f} s, twin {ts_tw:.0f} s, "
                      f"error {ts_tw - ts_ref:+.0f} s (60 s samples)")
            if action == "desaturate":
                h_ref = ref["h_wheels_norm_mNms"]
                print(f"  wheel momentum |h| error [mNms] {stats(tw['h_mNms'] - h_ref)}")
                n8 = 8
                rate_ref = (h_ref[0] - h_ref[n8]) / (t[n8] / 60.0)
                rate_tw = (tw["h_mNms"][0] - tw["h_mNms"][n8]) / (t[n8] / 60.0)
                print(f"  dumping rate over the first {n8} min: reference {rate_ref:.3f}, "
                      f"twin {rate_tw:.3f} mNms/min, error {100 * (rate_tw / rate_ref - 1):+.1f} %")
                half = int(np.argmax(h_ref <= 0.5 * h_ref[0]))
                if h_ref[half] <= 0.5 * h_ref[0]:
                    t_half_tw = t[int(np.argmax(tw["h_mNms"] <= 0.5 * tw["h_mNms"][0]))]
                    print(f"  time to dump half the momentum: reference {t[half]:.0f} s, twin "
                          f"{t_half_tw:.0f} s (60 s samples)")
                ref_x, check = reference_crossings(mission, ref)
                print(f"  (reference eclipse times from the trace orbit at 1 s; that shadow model "
                      f"meets the trace's penumbra samples within {check:.1f} s)")
                tw_x = fine_crossings(mission, start, float(t[-1]))
                pairs = []
                for kind, tc in ref_x:
                    same = [x for k, x in tw_x if k == kind]
                    if same:
                        near = min(same, key=lambda x, tc=tc: abs(x - tc))
                        pairs.append((kind, tc, near))
                for kind, tc, near in pairs:
                    print(f"  eclipse {kind}: reference {tc:7.0f} s, twin {near:7.0f} s, "
                          f"error {near - tc:+5.0f} s")
            if action == "drift":
                print("  (drift: no wheel torque in the twin; Basilisk keeps the last command, which "
                      "is zero after reset, so this trace is a fair comparison)")


if __name__ == "__main__":
    main()
