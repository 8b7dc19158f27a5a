"""The mission's wheel-speed failure rule and the motor's torque cut-off on every engine."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from schemas.loader import load_mission
from twin.engines.high_fidelity import flight_memory
from twin.engines.native import NativeEngine
from twin.engines.wheel_rule import WheelHold, cut_off
from twin.state import WHEEL_SPEED_LIMIT

ROOT = Path(__file__).resolve().parents[3]
REFERENCE = ROOT / "missions" / "reference_3u.yaml"
#: (fidelity, use the compiled kernel) of the native engine.
NATIVE = [("fast", True), ("fast", False), ("high", True), ("high", False)]


def _engine(overrides, fidelity="high", kernel=True, n=1):
    mission = load_mission(REFERENCE, [f"twin.fidelity={fidelity}", *overrides])
    eng = NativeEngine(mission, n, 86400.0)
    eng.use_kernel &= kernel
    if kernel and eng.use_kernel is False:
        pytest.skip("numba is not installed")
    eng.reset(np.arange(n), [np.random.default_rng(k) for k in range(n)])
    return mission, eng


def test_the_default_rule_fails_at_the_first_touch():
    assert load_mission(ROOT / "missions" / "lime.yaml").episode.failure.wheel_speed_limit.hold == 0


def test_wheel_hold_clock():
    """Touch at 2-3 s, back below at 4 s, at the limit again from 5 s."""
    at = [0, 1, 1, 0, 1, 1, 1, 1, 1]
    limit = np.array([1.0])
    fired = {}
    for hold in (0.0, 1.0, 3.0, 10.0):
        rule = WheelHold(1, 1, hold)
        fired[hold] = [t for t, a in enumerate(at, 1)
                       if rule.check(np.array([[2.0 * a]]), limit, np.array([float(t)]),
                                     np.array([True]))[0]]
    assert fired[0.0][0] == 2
    assert fired[1.0][0] == 3
    assert fired[3.0] == [8, 9]  # held from 5 s: 3 s at 8 s; 2-3 s was too short
    assert fired[10.0] == []
    rule = WheelHold(1, 1, 3.0)
    speeds = np.array([[0.0], [2.0], [2.0], [0.0], [2.0], [2.0], [2.0], [2.0], [2.0]])
    assert rule.first(0, speeds, limit, np.arange(1.0, 10.0)) == 7


def test_cut_off_is_basilisks_speed_saturation():
    limit = np.array([10.0, 10.0, 10.0, 10.0])
    speeds = np.array([10.0, 10.0, -10.5, 9.9])
    u = np.array([1e-3, -1e-3, -1e-3, 1e-3])
    np.testing.assert_array_equal(cut_off(u, speeds, limit), [0.0, -1e-3, 0.0, 1e-3])


@pytest.mark.parametrize(("fidelity", "kernel"), NATIVE)
@pytest.mark.parametrize("hold", [0.0, 100.0])
def test_a_wheel_held_at_its_limit_fails_after_the_hold(fidelity, kernel, hold):
    """Drifting with wheel x just past its limit (no motor torque, so it stays there): the
    episode fails at the first check with no hold, else once the hold has passed. The fast
    fidelity checks every substep (60 s here), the high one every second."""
    mission, eng = _engine([f"episode.failure.wheel_speed_limit.hold={hold} s"], fidelity, kernel)
    eng.state.wheel_speeds[0] = [1.001 * mission.reaction_wheels[0].max_speed, 0.0, 0.0]
    eng.state.omega_B[0] = 0.0
    first_check = 60.0 if fidelity == "fast" else 1.0
    expected = first_check if hold == 0 else first_check + (
        120.0 if fidelity == "fast" else hold)
    for _ in range(5):
        out = eng.advance(np.array([0]))
        if out.failure[0]:
            break
    assert out.failure[0] == WHEEL_SPEED_LIMIT
    assert out.failure_time_s[0] == pytest.approx(expected)


def _bench():
    spec = importlib.util.spec_from_file_location(
        "twin_fidelity", ROOT / "benchmarks" / "twin_fidelity.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _capture(start, hold_s, kernel):
    """A 60 s Sun capture on the high fidelity: (failure time or None, wheel speeds per s)."""
    mission, eng = _engine(["episode.decision_interval=1 s",
                            f"episode.failure.wheel_speed_limit.hold={hold_s} s"], "high", kernel)
    from twin.physics.attitude import mrp_to_dcm

    s = eng.state
    s.BN[0] = s.hold_BN[0] = mrp_to_dcm(start["sigma_BN"])
    s.omega_B[0], s.wheel_speeds[0] = start["omega_BN_B"], start["wheel_speeds"]
    a = np.array([mission.action_spec.index("charge")])
    speeds = [s.wheel_speeds[0].copy()]
    for _ in range(60):
        out = eng.advance(a)
        speeds.append(s.wheel_speeds[0].copy())
        if out.failure[0]:
            return float(out.failure_time_s[0]), np.array(speeds)
    return None, np.array(speeds)


@pytest.mark.parametrize("kernel", [True, False])
def test_a_touch_shorter_than_the_hold_recovers(kernel):
    """A tumbling capture that drives a wheel to its limit and back: it fails at the touch
    with no hold, and fails or survives as the declared hold is shorter or longer than the
    time the wheel stayed at its limit."""
    bench = _bench()
    mission = bench.capture_mission()
    w_max = np.array([w.max_speed for w in mission.reaction_wheels])
    start = bench.capture_starts(mission, 20, seed=100)[13]  # at the limit 4-14 s, only then
    none, speeds = _capture(start, 3600.0, kernel)
    assert none is None
    at = np.any(np.abs(speeds) >= w_max, axis=1)[1:]  # the checks at 1 s ... 60 s
    assert at.any() and not at[-1], "the capture should touch and recover"
    touch = int(np.argmax(at)) + 1
    held = 0  # [s] how long it stayed at the limit (checks each second, no break)
    while at[touch + held]:
        held += 1
    assert held >= 2 and not at[touch + held:].any()
    assert _capture(start, 0.0, kernel)[0] == pytest.approx(touch)
    assert _capture(start, held - 0.5, kernel)[0] == pytest.approx(touch + held)
    assert _capture(start, held + 0.5, kernel)[0] is None


@pytest.mark.parametrize("kernel", [True, False])
def test_high_fidelity_cuts_the_torque_of_a_wheel_at_its_limit(kernel):
    """A command in flight of +-u_max on wheels at +limit, +limit, half limit: the first is
    cut (it would spin faster), the second slows by u_max dt / Js, the third speeds up."""
    mission, eng = _engine(["episode.decision_interval=1 s"], "high", kernel)
    a = np.array([mission.action_spec.index("charge")])
    eng.advance(a)  # the memory now belongs to this state and action
    w = mission.reaction_wheels
    w_max, u_max, Js = w[0].max_speed, w[0].max_torque, w[0].inertia
    s = eng.state
    s.omega_B[0] = 0.0
    s.wheel_speeds[0] = [w_max, w_max, 0.5 * w_max]
    flight_memory(eng).u_next[0] = [u_max, -u_max, u_max]
    before = s.wheel_speeds[0].copy()
    eng.advance(a)
    change = s.wheel_speeds[0] - before
    step = u_max * 1.0 / Js
    assert abs(change[0]) < 1e-3 * step
    assert change[1] == pytest.approx(-step, rel=1e-3)
    assert change[2] == pytest.approx(step, rel=1e-3)


@pytest.mark.parametrize("kernel", [True, False])
def test_fast_fidelity_keeps_a_wheel_at_its_limit_from_spinning_faster(kernel):
    """One 60 s substep of charge from random attitudes with wheel x at its limit: it never
    gains speed; where the slew would have spun it up, the body keeps that momentum (the
    total is conserved up to the disturbance's impulse)."""
    n = 16
    mission, eng = _engine(["twin.integrator_step=60 s"], "fast", kernel, n=n)
    w_max = mission.reaction_wheels[0].max_speed
    s, p = eng.state, eng.plant
    s.wheel_speeds[:] = 0.0
    s.wheel_speeds[:, 0] = np.where(np.arange(n) % 2, -w_max, w_max)
    s.omega_B[:] = 0.0
    H0 = np.einsum("nji,nj->ni", s.BN, p.inertia * s.omega_B + s.wheel_speeds @ p.wheel_matrix.T)
    before = s.wheel_speeds[:, 0].copy()
    eng.advance(np.full(n, mission.action_spec.index("charge")))
    assert np.all(np.abs(s.wheel_speeds[:, 0]) <= np.abs(before))
    held = s.wheel_speeds[:, 0] == before
    assert held.any() and not held.all()
    H1 = np.einsum("nji,nj->ni", s.BN, p.inertia * s.omega_B + s.wheel_speeds @ p.wheel_matrix.T)
    impulse = np.linalg.norm(mission.disturbances.constant_torque_B) * 60.0
    assert np.max(np.linalg.norm(H1 - H0, axis=1)) < 1.5 * impulse


def test_a_negative_hold_is_an_error_naming_the_field():
    from schemas.errors import ConfigError

    with pytest.raises(ConfigError, match=r"failure\.wheel_speed_limit\.hold"):
        load_mission(REFERENCE, ["episode.failure.wheel_speed_limit.hold=-1 s"])
