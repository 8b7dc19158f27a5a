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

``--captures N`` adds the tumbling Sun captures: N random tumbling starts (3-6 deg/s, the
wheels loaded so that the capture drives some to their limit), each flown for 60 s under
``charge`` at 1 s samples by the high fidelity and by a reference built from Basilisk's own
modules in BSK-RL's order (:func:`capture_reference`: the spacecraft integrates, then the wheel
effector reads the command, then locationPointing, mrpFeedback and rwMotorTorque write the
next; the first tick runs no flight software). It prints the wheel-fraction error through each
run's first touch of a limit and how many touch times agree to the second.

    .venv/bin/python benchmarks/twin_fidelity.py [--fast-only] [--trace-field] [--reference DIR]
        [--captures N]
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


#: [s] Length of a tumbling capture run and its sample step.
CAPTURE_S, CAPTURE_DT = 60, 1.0


def capture_mission(path: Path = ROOT / "missions" / "reference_3u.yaml"):
    """The mission the captures fly: ``path`` at high fidelity, 1 s decisions (so every tick is
    a sample), the wheel rule's hold long enough that a touch does not end the run."""
    return load_mission(path, ["twin.fidelity=high", "episode.decision_interval=1 s",
                               "episode.failure.wheel_speed_limit.hold=1 h"])


def capture_starts(mission, n: int, seed: int = 0) -> list[dict[str, np.ndarray]]:
    """``n`` random tumbling starts: attitude uniform, body rate 3-6 deg/s about a random axis,
    wheel speeds drawn so that the body's and wheels' momentum is 0.8-1.1 of one wheel's."""
    from twin.physics.attitude import dcm_to_mrp, random_dcm

    rng = np.random.default_rng(seed)
    J = np.array(mission.spacecraft.inertia_B, dtype=float).diagonal()
    wheels = mission.reaction_wheels
    Js = np.array([w.inertia for w in wheels])
    w_max = np.array([w.max_speed for w in wheels])
    axes = np.array([w.axis_B for w in wheels], dtype=float)
    cap = float(np.min(Js * w_max))
    out = []
    for _ in range(n):
        axis = rng.normal(size=3)
        omega = np.radians(rng.uniform(3.0, 6.0)) * axis / np.linalg.norm(axis)
        h_w = rng.normal(size=3)
        h_w *= rng.uniform(0.8, 1.1) * cap / np.linalg.norm(h_w)
        speeds = np.clip((np.linalg.pinv(axes.T) @ (h_w - J * omega)) / Js, -0.95 * w_max,
                         0.95 * w_max)
        out.append({"sigma_BN": dcm_to_mrp(random_dcm(rng)), "omega_BN_B": omega,
                    "wheel_speeds": speeds})
    return out


def capture_twin(mission, start: dict[str, np.ndarray], seed: int = 0) -> dict[str, np.ndarray]:
    """The native engine's capture from ``start`` after a reset: wheel speeds at every second
    (row 0 the start), and the position and Sun it started at."""
    from twin.engines.native import NativeEngine
    from twin.physics.attitude import mrp_to_dcm

    eng = NativeEngine(mission, 1, CAPTURE_S)
    eng.reset(np.array([0]), [np.random.default_rng(seed)])
    s = eng.state
    s.BN[0] = s.hold_BN[0] = mrp_to_dcm(np.asarray(start["sigma_BN"], dtype=float))
    s.omega_B[0] = start["omega_BN_B"]
    s.wheel_speeds[0] = start["wheel_speeds"]
    r, sun = s.r_N[0].copy(), s.sun_N[0].copy()
    a = np.array([mission.action_spec.index("charge")])
    rows = [s.wheel_speeds[0].copy()]
    for _ in range(int(CAPTURE_S / CAPTURE_DT)):
        eng.advance(a)
        rows.append(s.wheel_speeds[0].copy())
    return {"wheel_speeds": np.array(rows), "r_N": r, "sun_N": sun}


def capture_reference(mission, start: dict[str, np.ndarray], r_N: np.ndarray,
                      sun_N: np.ndarray) -> np.ndarray:
    """Wheel speeds at every second of a Sun capture from ``start`` made with Basilisk's
    modules as BSK-RL orders them (see the module docstring): the hub at ``r_N`` (no gravity:
    over a minute only the Sun's direction matters, ``sun_N`` from there), the mission's
    wheels in ``ReactionWheelStateEffector`` (its torque and speed limits, so its own cut-off),
    its constant torque, ``simpleNav``, ``locationPointing`` with boresight rate damping,
    ``mrpFeedback`` (integral off) and ``rwMotorTorque``, all at 1 s."""
    from Basilisk.architecture import messaging
    from Basilisk.fswAlgorithms import locationPointing, mrpFeedback, rwMotorTorque
    from Basilisk.simulation import (
        extForceTorque,
        reactionWheelStateEffector,
        simpleNav,
        spacecraft,
    )
    from Basilisk.utilities import SimulationBaseClass, macros, simIncludeRW

    step = macros.sec2nano(CAPTURE_DT)
    sim = SimulationBaseClass.SimBaseClass()
    sim.CreateNewProcess("dynamics", 200).addTask(sim.CreateNewTask("dynTask", step))
    sim.CreateNewProcess("fsw", 100).addTask(sim.CreateNewTask("fswTask", step))
    sc = spacecraft.Spacecraft()
    sc.ModelTag = "spacecraft"
    sc.hub.mHub = float(mission.spacecraft.mass)
    sc.hub.r_BcB_B = [[0.0], [0.0], [0.0]]
    inertia = np.asarray(mission.spacecraft.inertia_B, dtype=float)
    sc.hub.IHubPntBc_B = inertia.tolist()
    sc.hub.r_CN_NInit = [[float(x)] for x in r_N]
    sc.hub.v_CN_NInit = [[0.0], [0.0], [0.0]]
    sc.hub.sigma_BNInit = [[float(x)] for x in start["sigma_BN"]]
    sc.hub.omega_BN_BInit = [[float(x)] for x in start["omega_BN_B"]]
    factory = simIncludeRW.rwFactory()
    rpm = 60.0 / (2 * np.pi)
    for w, speed in zip(mission.reaction_wheels, start["wheel_speeds"], strict=True):
        factory.create("custom", list(w.axis_B), Js=float(w.inertia), Omega=float(speed) * rpm,
                       Omega_max=float(w.max_speed) * rpm, u_max=float(w.max_torque),
                       RWModel=messaging.BalancedWheels)
    rw = reactionWheelStateEffector.ReactionWheelStateEffector()
    factory.addToSpacecraft("reactionWheels", rw, sc)
    ext = extForceTorque.ExtForceTorque()
    ext.extTorquePntB_B = [[float(x)] for x in mission.disturbances.constant_torque_B]
    sc.addDynamicEffector(ext)
    # BSK-RL's priorities: the spacecraft integrates before the wheel effector reads.
    sim.AddModelToTask("dynTask", sc, 2000)
    sim.AddModelToTask("dynTask", ext, 1999)
    sim.AddModelToTask("dynTask", rw, 997)
    nav = simpleNav.SimpleNav()
    nav.scStateInMsg.subscribeTo(sc.scStateOutMsg)
    sim.AddModelToTask("dynTask", nav, 996)
    sun_pay = messaging.EphemerisMsgPayload()
    sun_pay.r_BdyZero_N = [float(x) for x in np.asarray(r_N) + AU_SUN_M * np.asarray(sun_N)]
    sun_msg = messaging.EphemerisMsg().write(sun_pay)
    point = locationPointing.locationPointing()
    point.pHat_B = [float(x) for x in mission.solar_panels[
        [p.name for p in mission.solar_panels].index(
            mission.actions[mission.action_spec.index("charge")].panel
            or mission.solar_panels[0].name)].normal_B]
    point.useBoresightRateDamping = 1
    point.scAttInMsg.subscribeTo(nav.attOutMsg)
    point.scTransInMsg.subscribeTo(nav.transOutMsg)
    point.celBodyInMsg.subscribeTo(sun_msg)
    vc = messaging.VehicleConfigMsgPayload()
    vc.ISCPntB_B = [float(x) for x in inertia.ravel()]
    vc_msg = messaging.VehicleConfigMsg().write(vc)
    mrp = mrpFeedback.mrpFeedback()
    mrp.guidInMsg.subscribeTo(point.attGuidOutMsg)
    mrp.vehConfigInMsg.subscribeTo(vc_msg)
    mrp.K, mrp.P = float(mission.control.K), float(mission.control.P)
    mrp.Ki, mrp.integralLimit = -1.0, 0.0
    motor = rwMotorTorque.rwMotorTorque()
    motor.rwParamsInMsg.subscribeTo(factory.getConfigMessage())
    motor.vehControlInMsg.subscribeTo(mrp.cmdTorqueOutMsg)
    motor.controlAxes_B = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    rw.rwMotorCmdInMsg.subscribeTo(motor.rwMotorTorqueOutMsg)
    for k, mod in enumerate((point, mrp, motor)):
        sim.AddModelToTask("fswTask", mod, 10 - k)
    rec = rw.rwSpeedOutMsg.recorder()
    sim.AddModelToTask("dynTask", rec)
    sim.InitializeSimulation()
    # BSK-RL's reset: the first tick runs without flight software.
    sim.disableTask("fswTask")
    sim.ConfigureStopTime(0)
    sim.ExecuteSimulation()
    sim.enableTask("fswTask")
    sim.ConfigureStopTime(macros.sec2nano(float(CAPTURE_S)))
    sim.ExecuteSimulation()
    return np.asarray(rec.wheelSpeeds, dtype=float)[:, : len(mission.reaction_wheels)]


#: [m] The Sun's distance for the capture reference's ephemeris (its direction is what counts).
AU_SUN_M = 1.496e11


def first_touch(speeds: np.ndarray, w_max: np.ndarray) -> int:
    """Sample index of the first wheel at its limit (-1: none)."""
    at = np.any(np.abs(speeds) >= w_max, axis=1)
    return int(np.argmax(at)) if at.any() else -1


def capture_comparison(mission, n: int, seed: int = 0) -> list[dict[str, float]]:
    """Per start: the twin's and the reference's first touch [s] (-1: none), the largest
    wheel-fraction difference through the first touch and over the whole run (past a touch:
    the cut-off), and whether a wheel is still at its limit at the end."""
    w_max = np.array([w.max_speed for w in mission.reaction_wheels])
    rows = []
    for k, start in enumerate(capture_starts(mission, n, seed)):
        tw = capture_twin(mission, start, seed + k)
        ref = capture_reference(mission, start, tw["r_N"], tw["sun_N"])
        m = min(len(ref), len(tw["wheel_speeds"]))
        t_tw, t_ref = first_touch(tw["wheel_speeds"][:m], w_max), first_touch(ref[:m], w_max)
        upto = m if max(t_tw, t_ref) < 0 else max(t_tw, t_ref) + 1
        err = np.abs(tw["wheel_speeds"][:m] - ref[:m]) / w_max
        rows.append({"touch_twin_s": t_tw * CAPTURE_DT if t_tw >= 0 else -1.0,
                     "touch_ref_s": t_ref * CAPTURE_DT if t_ref >= 0 else -1.0,
                     "wheel_error": float(err[:upto].max()), "wheel_error_run": float(err.max()),
                     "touching_end_twin": bool(np.any(np.abs(tw["wheel_speeds"][m - 1]) >= w_max)),
                     "touching_end_ref": bool(np.any(np.abs(ref[m - 1]) >= w_max))})
    return rows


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


def print_captures(n: int, seed: int = 0) -> None:
    """The tumbling-capture rows (see the module docstring)."""
    rows = capture_comparison(capture_mission(), n, seed)
    touched = [r for r in rows if r["touch_ref_s"] >= 0 or r["touch_twin_s"] >= 0]
    same = sum(r["touch_ref_s"] == r["touch_twin_s"] for r in touched)
    err = np.array([r["wheel_error"] for r in rows])
    recover_ref = sum(r["touch_ref_s"] >= 0 and not r["touching_end_ref"] for r in rows)
    recover_tw = sum(r["touch_twin_s"] >= 0 and not r["touching_end_twin"] for r in rows)
    print(f"== tumbling Sun captures: {n} starts, {CAPTURE_S} s of charge at 1 s, high fidelity "
          "vs Basilisk's modules in BSK-RL's order ==")
    print(f"  runs touching a wheel limit: reference {sum(r['touch_ref_s'] >= 0 for r in rows)}, "
          f"twin {sum(r['touch_twin_s'] >= 0 for r in rows)}; first touch at the same second: "
          f"{same} of {len(touched)}")
    print(f"  wheel fraction error through the first touch: {stats(err)}")
    print(f"  touched and back under the limit at {CAPTURE_S} s: reference {recover_ref}, "
          f"twin {recover_tw}")
    print(f"  wheel fraction error over the whole run (past the touch): "
          f"{stats(np.array([r['wheel_error_run'] for r in rows]))}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reference", type=Path, default=DEFAULT_REF)
    ap.add_argument("--fast-only", action="store_true")
    ap.add_argument("--trace-field", action="store_true",
                    help="high fidelity's magnetorquers in BSK-RL's centred dipole")
    ap.add_argument("--captures", type=int, default=0,
                    help="tumbling Sun captures against Basilisk's modules (e.g. 100)")
    args = ap.parse_args()
    if args.captures:
        print_captures(args.captures)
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
