"""The compiled high fidelity (twin.engines.high_kernel) against the numpy path it mirrors
(twin.engines.high_fidelity).

They differ only in rounding (numpy's SIMD functions and BLAS products against the C library
and plain loops): over one interval from the same state and flight-software memory they agree
to ~1e-11 of each field's scale (1e-9 through a violent capture), and to 1e-8 over short
rollouts.
"""

from __future__ import annotations

import numpy as np
import pytest

from schemas.loader import load_mission
from twin.core import TwinCore
from twin.engines.high_fidelity import flight_memory

pytest.importorskip("numba")

THRUSTERS = (
    'thrusters=[{name: t1, position_B: ["0.1 m", "0 m", "0 m"], direction_B: [0, 1, 0], '
    'max_thrust: "1 mN", power: "2 W"}, {name: t2, position_B: ["0 m", "0.1 m", "0 m"], '
    'direction_B: [0, 0, 1], max_thrust: "1 mN", power: "2 W"}]'
)
VARIANTS = {
    "lime": ("lime.yaml", []),
    # eccentric orbit, four wheels in a pyramid, nadir desaturation and payload
    "sixu": ("sixu.yaml", []),
    "reference_3u": ("reference_3u.yaml", []),
    "thrusters_and_inertial_hold": (
        "lime.yaml", ["actions.1.pointing=inertial", "magnetorquers=[]", THRUSTERS]
    ),
    "held_wheels": ("reference_3u.yaml", ["episode.failure.wheel_speed_limit.hold=20 s"]),
    "altitude_low": ("lime.yaml", []),  # min_altitude raised past the orbit, below
}
STATE_FIELDS = ("BN", "hold_BN", "omega_B", "wheel_speeds", "charge_J", "battery_power_W", "r_N",
                "v_N", "sun_N", "sunlit", "B_N", "t_s", "action")
MEMORY_FIELDS = ("u_next", "sigma_BR_old", "has_old", "t_s", "action")


def _mission(request, variant):
    name, overrides = VARIANTS[variant]
    mission = load_mission(request.config.rootpath / "missions" / name,
                           ["twin.fidelity=high", "episode.decision_interval=90 s", *overrides])
    if variant == "altitude_low":  # the loader rejects this, so copy around it
        orbit = mission.orbit.model_copy(update={"min_altitude": 600e3})
        mission = mission.model_copy(update={"orbit": orbit})
    return mission


def _pair(mission, n: int, seed: int) -> tuple[TwinCore, TwinCore]:
    cores = []
    for use_kernel in (True, False):
        core = TwinCore(mission, n, 5 * 86400.0)
        core.engine.use_kernel = use_kernel
        for i in range(n):
            core.seed(i, seed + i)
        core.reset(np.arange(n))
        cores.append(core)
    return cores[0], cores[1]


def _load_wheels(core: TwinCore, fraction: float) -> None:
    """Spin every copy's wheels to ``fraction`` of their limits, alternating signs, so that
    captures touch the limits (the cut-off and the rule's clocks get exercised)."""
    s, w_max = core.engine.state, core.plant.wheel_max_speed
    signs = np.where(np.arange(s.wheel_speeds.size).reshape(s.wheel_speeds.shape) % 2, -1, 1)
    s.wheel_speeds[...] = fraction * signs * w_max
    s.omega_B[...] = np.radians(4.0) * np.sign(s.omega_B)


def _assert_close(k_state, p_state, rtol: float) -> None:
    for name in STATE_FIELDS:
        k, p = getattr(k_state, name), getattr(p_state, name)
        scale = max(float(np.max(np.abs(p))), 1e-300)
        err = float(np.max(np.abs(k - p))) / scale
        assert err <= rtol, f"{name}: kernel and numpy path differ by {err:.2e} of {scale:.3g}"


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_one_interval_matches_the_numpy_path(request, variant):
    mission = _mission(request, variant)
    n = 6
    kernel, ref = _pair(mission, n, seed=100)
    assert kernel.engine.use_kernel and not ref.engine.use_kernel
    if variant == "held_wheels":
        for core in (kernel, ref):
            _load_wheels(core, 0.8)
    rng = np.random.default_rng(7)
    for _ in range(5):
        # Both start the interval from the numpy path's state and memory.
        for name in STATE_FIELDS:
            getattr(kernel.engine.state, name)[...] = getattr(ref.engine.state, name)
        mk, mp = flight_memory(kernel.engine), flight_memory(ref.engine)
        for name in MEMORY_FIELDS:
            getattr(mk, name)[...] = getattr(mp, name)
        kernel.engine.wheel_hold.since_s[...] = ref.engine.wheel_hold.since_s
        action = rng.integers(0, len(mission.actions), n)
        out_k, out_p = kernel.engine.advance(action), ref.engine.advance(action)
        # A violent capture amplifies rounding within the interval.
        _assert_close(kernel.engine.state, ref.engine.state,
                      rtol=1e-9 if variant == "held_wheels" else 1e-11)
        for name in MEMORY_FIELDS:
            np.testing.assert_allclose(getattr(mk, name), getattr(mp, name), rtol=1e-9,
                                       atol=1e-15, err_msg=name)
        np.testing.assert_array_equal(out_k.failure, out_p.failure)
        np.testing.assert_allclose(out_k.failure_time_s, out_p.failure_time_s, rtol=1e-12)
        np.testing.assert_allclose(out_k.magnetorquer_energy_J, out_p.magnetorquer_energy_J,
                                   rtol=1e-9, atol=1e-12)
        np.testing.assert_array_equal(np.isnan(kernel.engine.wheel_hold.since_s),
                                      np.isnan(ref.engine.wheel_hold.since_s))
        if variant != "held_wheels":  # start the next interval alive
            for core in (kernel, ref):
                failed = np.flatnonzero(out_p.failure)
                if len(failed):
                    core.reset(failed)
    if variant == "altitude_low":
        assert np.all(out_p.failure == 3)
    if variant == "held_wheels":
        assert np.any(~np.isnan(ref.engine.wheel_hold.since_s)), "no wheel reached its limit"


@pytest.mark.parametrize("variant", ["lime", "sixu"])
def test_short_rollouts_match_the_numpy_path(request, variant):
    mission = _mission(request, variant)
    n = 4
    kernel, ref = _pair(mission, n, seed=200)
    rng = np.random.default_rng(3)
    for _ in range(6):
        action = np.where(rng.random(n) < 0.4, 0, rng.integers(1, len(mission.actions), n))
        bk, bp = kernel.step(action), ref.step(action)
        _assert_close(kernel.engine.state, ref.engine.state, rtol=1e-8)
        np.testing.assert_allclose(bk.reward, bp.reward, rtol=1e-8, atol=1e-12)
        np.testing.assert_array_equal(bk.terminated, bp.terminated)
