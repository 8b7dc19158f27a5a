"""Tumbling Sun captures against reference runs made with Basilisk's own modules in BSK-RL's
order (``benchmarks/twin_fidelity.py``: ``capture_reference``), and the wheel rule on the
Basilisk engine. Needs the optional ``basilisk`` extra (PyPI ``bsk``); skips without it."""

from __future__ import annotations

import dataclasses
import importlib.util
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("Basilisk")

from schemas.loader import load_mission  # noqa: E402
from twin.core import TwinCore  # noqa: E402
from twin.state import WHEEL_SPEED_LIMIT  # noqa: E402

ROOT = Path(__file__).resolve().parents[3]


def _bench():
    spec = importlib.util.spec_from_file_location(
        "twin_fidelity", ROOT / "benchmarks" / "twin_fidelity.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_high_fidelity_captures_as_basilisk_does():
    """Ten tumbling starts, 60 s of charge at 1 s samples: the same first touch of a wheel
    limit to the second, and the wheel fractions within 0.01 through it. Past the touch the
    runs are still close (both cut the motor at the limit) though no longer pinned."""
    bench = _bench()
    rows = bench.capture_comparison(bench.capture_mission(), 10, seed=100)
    touches = [r for r in rows if r["touch_ref_s"] >= 0]
    assert len(touches) >= 3
    assert [r["touch_twin_s"] for r in rows] == [r["touch_ref_s"] for r in rows]
    assert max(r["wheel_error"] for r in rows) < 0.01
    assert [r["touching_end_twin"] for r in rows] == [r["touching_end_ref"] for r in rows]


def _basilisk_held_failure(hold: float) -> float:
    """Drifting on the Basilisk engine with wheel x just past its limit: the failure time."""
    mission = load_mission(ROOT / "missions" / "reference_3u.yaml", [
        "twin.engine=basilisk", f"episode.failure.wheel_speed_limit.hold={hold} s"])
    core = TwinCore(mission, 1, 86400.0)
    core.seed(0, 0)
    core.reset(np.array([0]))
    state = core.state(0)
    w_max = mission.reaction_wheels[0].max_speed
    core.engine.set_state(0, dataclasses.replace(
        state, wheel_speeds=np.array([1.001 * w_max, 0.0, 0.0]), omega_BN_B=np.zeros(3)))
    for _ in range(3):
        out = core.engine.advance(np.array([0]))
        if out.failure[0]:
            break
    assert out.failure[0] == WHEEL_SPEED_LIMIT
    return float(out.failure_time_s[0])


def test_basilisk_engine_fails_after_the_hold():
    """With no hold the failure comes at the engine's first check (its first sample, within
    a tick of the start); with a hold of 100 s exactly 100 s later (no motor torque in drift,
    so the wheel stays past its limit)."""
    first = _basilisk_held_failure(0.0)
    assert first <= 1.0
    assert _basilisk_held_failure(100.0) == pytest.approx(first + 100.0)


def test_basilisk_engine_cuts_the_motor_at_the_limit():
    """Charge from random attitudes with wheel x started at its limit: in no 1 s tick that
    starts at the limit does the wheel gain more than the body's coupling could give it
    (the motor's step would be u_max dt / Js = 62.5 rad/s); somewhere it is held there."""
    mission = load_mission(ROOT / "missions" / "reference_3u.yaml", [
        "twin.engine=basilisk", "episode.failure.wheel_speed_limit.hold=1 h"])
    w_max = mission.reaction_wheels[0].max_speed
    charge = mission.action_spec.index("charge")
    held = 0
    for seed in range(4):
        core = TwinCore(mission, 1, 86400.0)
        core.seed(0, seed)
        core.reset(np.array([0]))
        core.engine.set_state(0, dataclasses.replace(
            core.state(0), wheel_speeds=np.array([w_max, 0.0, 0.0]), omega_BN_B=np.zeros(3)))
        sim = core.engine._sims[0]
        sim.apply(charge)
        x = np.abs(sim.run(120.0).wheel_speeds[:, 0])
        at = x[:-1] >= w_max
        assert np.all(x[1:][at] - x[:-1][at] < 1.0)
        held += int(at.sum())
    assert held >= 3
