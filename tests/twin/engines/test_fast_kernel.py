"""The compiled fast fidelity (twin.engines.fast_kernel) against the numpy path it mirrors (twin.engines.native).

The two differ only in rounding (numpy's SIMD transcendental functions and BLAS products against
the C library and plain loops), so they agree to ~1e-12 over one interval from the same state and
to 1e-9 over short rollouts. Longer lime rollouts that mix drift and control amplify rounding
about tenfold every dozen steps, on either path, so they are not compared here.
"""

from __future__ import annotations

import numpy as np
import pytest

import twin
from schemas.loader import load_mission
from twin.core import TwinCore

pytest.importorskip("numba")

THRUSTERS = (
    'thrusters=[{name: t1, position_B: ["0.1 m", "0 m", "0 m"], direction_B: [0, 1, 0], '
    'max_thrust: "1 mN", power: "2 W"}, {name: t2, position_B: ["0 m", "0.1 m", "0 m"], '
    'direction_B: [0, 0, 1], max_thrust: "1 mN", power: "2 W"}]'
)
VARIANTS = {
    "lime": ("lime.yaml", []),
    # eccentric orbit, four wheels in a pyramid, a nadir-pointing payload
    "sixu": ("sixu.yaml", []),
    "reference_3u": ("reference_3u.yaml", []),
    "thrusters_and_inertial_hold": (
        "lime.yaml", ["actions.1.pointing=inertial", "magnetorquers=[]", THRUSTERS]
    ),
    "odd_substeps": ("lime.yaml", ["twin.integrator_step=100 s", "twin.eclipse_step=7 s"]),
    "altitude_low": ("lime.yaml", []),  # min_altitude raised past the orbit, below
}
STATE_FIELDS = ("BN", "hold_BN", "omega_B", "wheel_speeds", "charge_J", "battery_power_W", "r_N",
                "v_N", "sun_N", "sunlit", "B_N", "t_s", "action")


def _mission(request, variant):
    name, overrides = VARIANTS[variant]
    mission = load_mission(request.config.rootpath / "missions" / name, overrides)
    if variant == "altitude_low":  # the loader rejects this, so copy around it
        orbit = mission.orbit.model_copy(update={"min_altitude": 600e3})
        mission = mission.model_copy(update={"orbit": orbit})
    return mission


def _pair(mission, n: int, seed: int) -> tuple[TwinCore, TwinCore]:
    """Two cores of ``n`` identically seeded copies: the kernel's and the numpy path's."""
    cores = []
    for use_kernel in (True, False):
        core = TwinCore(mission, n, 5 * 86400.0)
        core.engine.use_kernel = use_kernel
        for i in range(n):
            core.seed(i, seed + i)
        core.reset(np.arange(n))
        cores.append(core)
    assert cores[0].engine.use_kernel and not cores[1].engine.use_kernel
    return cores[0], cores[1]


def _assert_close(kernel_state, numpy_state, rtol: float) -> None:
    """Every state field within ``rtol`` of that field's largest magnitude over the batch."""
    for name in STATE_FIELDS:
        k, p = getattr(kernel_state, name), getattr(numpy_state, name)
        scale = max(float(np.max(np.abs(p))), 1e-300)
        err = float(np.max(np.abs(k - p))) / scale
        assert err <= rtol, f"{name}: kernel and numpy path differ by {err:.2e} of {scale:.3g}"


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_one_interval_matches_the_numpy_path(request, variant):
    mission = _mission(request, variant)
    n = 24
    kernel, ref = _pair(mission, n, seed=100)
    rng = np.random.default_rng(7)
    for _ in range(8):
        # Both start the interval from the numpy path's state, so rounding cannot build up.
        for name in STATE_FIELDS:
            getattr(kernel.engine.state, name)[...] = getattr(ref.engine.state, name)
        action = rng.integers(0, len(mission.actions), n)
        out_k, out_p = kernel.engine.advance(action), ref.engine.advance(action)
        _assert_close(kernel.engine.state, ref.engine.state, rtol=1e-12)
        np.testing.assert_array_equal(out_k.failure, out_p.failure)
        np.testing.assert_allclose(out_k.failure_time_s, out_p.failure_time_s, rtol=1e-12)
        for name in ("magnetorquer_energy_J", "slew_angle_rad"):
            np.testing.assert_allclose(getattr(out_k, name), getattr(out_p, name), rtol=1e-9,
                                       atol=1e-12 * max(np.max(getattr(out_p, name)), 1e-300))
    if variant == "altitude_low":
        assert np.all(out_p.failure == 3)


@pytest.mark.parametrize("variant", ["lime", "sixu", "thrusters_and_inertial_hold"])
def test_short_rollouts_match_the_numpy_path(request, variant):
    mission = _mission(request, variant)
    n = 16
    kernel, ref = _pair(mission, n, seed=200)
    rng = np.random.default_rng(3)
    for _ in range(12):
        action = np.where(rng.random(n) < 0.5, 0, rng.integers(1, len(mission.actions), n))
        bk, bp = kernel.step(action), ref.step(action)
        _assert_close(kernel.engine.state, ref.engine.state, rtol=1e-9)
        np.testing.assert_allclose(bk.reward, bp.reward, rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(bk.obs, bp.obs, rtol=1e-6, atol=1e-7)
        np.testing.assert_array_equal(bk.terminated, bp.terminated)


def test_vec_env_copies_equal_single_envs_bit_for_bit(lime):
    """With the kernel, copy i of a vector env is a single env seeded seed + i, exactly."""
    n, seed = 3, 40
    venv = twin.make_vec_env(lime, n, seed=seed, duration_s=20 * 3600.0)
    assert venv.core.engine.use_kernel
    vobs = venv.reset()
    envs = [twin.make_env(lime, duration_s=20 * 3600.0) for _ in range(n)]
    sobs = np.stack([e.reset(seed=seed + i)[0] for i, e in enumerate(envs)])
    np.testing.assert_array_equal(vobs, sobs)
    rng = np.random.default_rng(0)
    for _ in range(40):
        a = rng.integers(0, len(lime.actions), n)
        vobs, vrew, vdone, _ = venv.step(a)
        steps = [e.step(int(a[i])) for i, e in enumerate(envs)]
        for i, (obs, rew, term, trunc, _) in enumerate(steps):
            assert vrew[i] == np.float32(rew)
            assert vdone[i] == (term or trunc)
            if term or trunc:  # the vector env has reset this copy from the same generator
                obs, _ = envs[i].reset()
            np.testing.assert_array_equal(vobs[i], obs)
            np.testing.assert_array_equal(venv.core.engine.state.BN[i],
                                          envs[i].unwrapped.core.engine.state.BN[0])
    assert venv.core.steps.min() < 40  # some copy finished and restarted on the way


def test_compiled_mrps_are_the_numpy_bits():
    from twin.engines import fast_kernel
    from twin.physics.attitude import dcm_to_mrp, quaternion_to_dcm

    rng = np.random.default_rng(5)
    q = rng.normal(size=(400, 4))
    for k in range(4):  # each branch of Sheppard's method, and near-identity / near-180 deg
        others = [j for j in range(4) if j != k]
        q[100 * k:100 * k + 50, others] *= 1e-9
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    C = quaternion_to_dcm(q)
    out = np.empty((len(C), 3))
    fast_kernel.dcm_to_mrp(C, out)
    np.testing.assert_array_equal(out, dcm_to_mrp(C))
