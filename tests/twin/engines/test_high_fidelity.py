"""The high fidelity's flight software: Basilisk's locationPointing and mrpFeedback, BSK-RL's order
of operations, and the Basilisk (BSK-RL) reference traces."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

import twin
from schemas.loader import load_mission
from twin.engines.high_fidelity import mrp_feedback, sun_guidance
from twin.physics.attitude import mrp_to_dcm
from twin.state import SatState

ROOT = Path(__file__).resolve().parents[3]
#: The Basilisk (BSK-RL) reference traces (see its README.md).
REF = ROOT / "tests" / "data" / "basilisk"
REFERENCE = ROOT / "missions" / "reference_3u.yaml"

#: Nav states the guidance and control are checked on: (sigma_BN, omega_BN_B [rad/s]) at 1 s.
NAV = [
    ([0.1, 0.2, -0.3], [1e-3, -1e-3, 5e-4]),
    ([0.102, 0.197, -0.301], [8e-3, -2e-4, 1.5e-3]),
    ([0.108, 0.193, -0.303], [2.1e-2, 1.1e-3, 2.7e-3]),
    ([0.121, 0.187, -0.306], [1.7e-2, 4.8e-3, 6.4e-3]),
]
SUN_N = np.array([0.99, 0.1, 0.05]) * 1.496e11  # [m] Sun from the Earth
R_N = np.array([6871e3, 0.0, 0.0])
PANEL_B = np.array([0.0, 0.0, -1.0])


def _basilisk_guidance():
    """locationPointing as BSK-RL sets it up, fed NAV at 1 s: (sigma_BR, omega_BR_B, omega_RN_B)."""
    pytest.importorskip("Basilisk")
    from Basilisk.architecture import messaging
    from Basilisk.fswAlgorithms import locationPointing
    from Basilisk.utilities import SimulationBaseClass, macros

    sim = SimulationBaseClass.SimBaseClass()
    proc = sim.CreateNewProcess("fsw", 100)
    proc.addTask(sim.CreateNewTask("task", macros.sec2nano(1.0)))
    module = locationPointing.locationPointing()
    module.pHat_B = list(PANEL_B)
    module.useBoresightRateDamping = 1
    att, trans, ephem = messaging.NavAttMsg(), messaging.NavTransMsg(), messaging.EphemerisMsg()
    t_pay = messaging.NavTransMsgPayload()
    t_pay.r_BN_N = list(R_N)
    trans.write(t_pay)
    e_pay = messaging.EphemerisMsgPayload()
    e_pay.r_BdyZero_N = list(SUN_N)
    ephem.write(e_pay)
    a_pay = messaging.NavAttMsgPayload()
    a_pay.sigma_BN, a_pay.omega_BN_B = NAV[0]
    att.write(a_pay)
    module.scAttInMsg.subscribeTo(att)
    module.scTransInMsg.subscribeTo(trans)
    module.celBodyInMsg.subscribeTo(ephem)
    sim.AddModelToTask("task", module)
    sim.InitializeSimulation()
    out = []
    for k, (sigma, omega) in enumerate(NAV):
        a_pay = messaging.NavAttMsgPayload()
        a_pay.sigma_BN, a_pay.omega_BN_B = sigma, omega
        att.write(a_pay, macros.sec2nano(float(k)))
        sim.ConfigureStopTime(macros.sec2nano(float(k)))
        sim.ExecuteSimulation()
        g = module.attGuidOutMsg.read()
        out.append(tuple(np.array(x, dtype=float) for x in (g.sigma_BR, g.omega_BR_B, g.omega_RN_B)))
    return out


def _twin_guidance():
    sigma_old, has_old = np.zeros(3), np.array(False)
    out = []
    for sigma, omega in NAV:
        to_sun = SUN_N - R_N
        sun_B = mrp_to_dcm(np.array(sigma)) @ (to_sun / np.linalg.norm(to_sun))
        sigma_BR, omega_BR = sun_guidance(PANEL_B, sun_B, np.array(omega), sigma_old, has_old, 1.0)
        out.append((sigma_BR, omega_BR, np.array(omega) - omega_BR))
        sigma_old, has_old = sigma_BR, np.array(True)
    return out


def test_sun_guidance_is_basilisk_location_pointing():
    """sigma_BR, the backward-difference rate error with boresight damping (none on the first
    call), and omega_RN_B, tick by tick."""
    for k, (bsk, tw) in enumerate(zip(_basilisk_guidance(), _twin_guidance(), strict=True)):
        for name, b, t in zip(("sigma_BR", "omega_BR_B", "omega_RN_B"), bsk, tw, strict=True):
            np.testing.assert_allclose(t, b, rtol=1e-9, atol=1e-15, err_msg=f"tick {k}: {name}")


def test_control_law_is_basilisk_mrp_feedback():
    """mrpFeedback with BSK-RL's links (guidance and vehicle config only; integral off)."""
    pytest.importorskip("Basilisk")
    from Basilisk.architecture import messaging
    from Basilisk.fswAlgorithms import mrpFeedback
    from Basilisk.utilities import SimulationBaseClass, macros

    J = np.array([0.006666666666666668, 0.04186666666666667, 0.04186666666666667])
    K, P = 1e-4, 2e-3
    sim = SimulationBaseClass.SimBaseClass()
    proc = sim.CreateNewProcess("fsw", 100)
    proc.addTask(sim.CreateNewTask("task", macros.sec2nano(1.0)))
    module = mrpFeedback.mrpFeedback()
    module.K, module.P, module.Ki, module.integralLimit = K, P, -1.0, 2.0 / -1.0 * 0.1
    vc = messaging.VehicleConfigMsgPayload()
    vc.ISCPntB_B = list(np.diag(J).ravel())
    vc_msg = messaging.VehicleConfigMsg().write(vc)
    guid = messaging.AttGuidMsg()
    module.guidInMsg.subscribeTo(guid)
    module.vehConfigInMsg.subscribeTo(vc_msg)
    sim.AddModelToTask("task", module)
    for k, (sigma_BR, omega_BR, omega_RN) in enumerate(_twin_guidance()):
        pay = messaging.AttGuidMsgPayload()
        pay.sigma_BR, pay.omega_BR_B, pay.omega_RN_B = list(sigma_BR), list(omega_BR), list(omega_RN)
        guid.write(pay, macros.sec2nano(float(k)))
        if k == 0:
            sim.InitializeSimulation()
        sim.ConfigureStopTime(macros.sec2nano(float(k)))
        sim.ExecuteSimulation()
        bsk = np.array(module.cmdTorqueOutMsg.read().torqueRequestBody)
        ours = mrp_feedback(K, P, J, sigma_BR, omega_BR, omega_BR + omega_RN)
        np.testing.assert_allclose(ours, bsk, rtol=1e-9, atol=1e-15, err_msg=f"tick {k}")


def _reference_env(overrides=()):
    mission = load_mission(REFERENCE, ["twin.fidelity=high", *overrides])
    return mission, twin.make_env(mission, seed=0)


def _trace_start(mission) -> SatState:
    return SatState(
        sim_time_s=0.0, epoch=mission.orbit.epoch_utc,
        r_BN_N=np.array([6871e3, 0.0, 0.0]), v_BN_N=np.array([0.0, 4731.0098, 5969.0488]),
        sigma_BN=np.array([0.1, 0.2, -0.3]), omega_BN_B=np.array([1e-3, -1e-3, 5e-4]),
        wheel_speeds=np.array([104.72, -157.08, 209.44]), battery_charge_J=36000.0,
        battery_capacity_J=72000.0, battery_power_W=0.0, sun_B=np.zeros(3), eclipse=False,
        shadow_factor=1.0, B_B=np.zeros(3), action=-1, BN=np.eye(3),
        wheel_max_speed=np.full(3, 628.3185307179587),
    )


def _rollout(action: str, steps: int):
    mission, env = _reference_env(["episode.decision_interval='1 s'"])
    env.unwrapped.set_state(_trace_start(mission))
    a = mission.action_spec.index(action)
    for _ in range(steps):
        env.step(a)
    s = env.unwrapped.state
    return np.concatenate((s.sigma_BN, s.omega_BN_B, s.wheel_speeds, [s.battery_charge_J]))


def test_wheels_apply_the_command_one_step_late():
    """BSK-RL's tick: the spacecraft integrates, the wheels read the command, then the flight
    software writes the next. After reset the first command (from the state at 1 s) acts from
    2 s, so two seconds of charge are two seconds of drift and the third is not."""
    np.testing.assert_array_equal(_rollout("charge", 2), _rollout("drift", 2))
    assert np.abs(_rollout("charge", 3)[6:9] - _rollout("drift", 3)[6:9]).max() > 1e-3


def test_a_new_episode_starts_with_no_command_in_flight():
    mission, env = _reference_env()
    a = mission.action_spec.index("charge")
    runs = []
    for _ in range(2):
        env.reset(seed=4)
        for _ in range(3):
            env.step(a)
        runs.append(env.unwrapped.state.wheel_speeds.copy())
    np.testing.assert_array_equal(runs[0], runs[1])


def _benchmark():
    spec = importlib.util.spec_from_file_location("twin_fidelity", ROOT / "benchmarks" /
                                                  "twin_fidelity.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize(("action", "trace", "wheel_max", "battery_max"), [
    ("charge", "cubesat3u_charge_30_60s.csv", 0.01, 0.005),
    ("desaturate", "cubesat3u_mtb_desat_60s.csv", 0.05, 0.005),
])
def test_high_fidelity_follows_the_bsk_rl_traces(action, trace, wheel_max, battery_max):
    """Wheel speed and battery fractions within the issue's aims (wheels 0.05, battery 0.02),
    here tighter where the twin now reaches it; the desaturation trace keeps the field
    difference (IGRF-13 here, BSK-RL's centred dipole there)."""
    bench = _benchmark()
    start = json.loads((REF / "params_cubesat3u.json").read_text())["initial_state"]
    ref = bench.read_trace(REF / trace)
    mission = load_mission(REFERENCE, ["twin.fidelity=high"])
    steps = 60 if action == "desaturate" else len(ref["sim_time_s"]) - 1
    tw = bench.run(mission, start, action, steps)
    ref_w = np.stack([ref[f"wheel_frac_{i}"][: steps + 1] for i in (1, 2, 3)], axis=1)
    assert np.abs(tw["wheels"] - ref_w).max() < wheel_max
    assert np.abs(tw["battery"] - ref["battery_charge_fraction"][: steps + 1]).max() < battery_max
