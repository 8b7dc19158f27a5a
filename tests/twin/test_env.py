"""The twin's envs: Gymnasium and SB3 contracts, determinism, failures, drift semantics."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import twin
from schemas.loader import load_mission
from twin.baselines import constant_policy, evaluate, rule_based_policy


@pytest.fixture(scope="module")
def lime_short(lime_path):
    return load_mission(lime_path)


def test_check_env_passes(lime):
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # unbounded Box and no registered spec are intended
        check_env(twin.make_env(lime, duration_s=3000.0), skip_render_check=True)


def test_spaces_follow_the_specs(lime):
    env = twin.make_env(lime)
    assert env.observation_space.shape == (lime.observation_spec.size,)
    assert env.action_space.n == len(lime.actions)
    obs, _ = env.reset(seed=3)
    s = env.unwrapped.state
    spec = lime.observation_spec
    i = spec.index("battery_charge_fraction")
    assert obs[i] == pytest.approx(s.battery_charge_fraction / spec.components[i].scale, rel=1e-6)
    j = spec.index("omega_BN_B[2]")
    assert obs[j] == pytest.approx(s.omega_BN_B[2] / spec.components[j].scale, rel=1e-5)
    k = spec.index("wheel_speed_fraction[1]")
    assert obs[k] == pytest.approx(s.wheel_speeds[1] / s.wheel_max_speed[1], rel=1e-5)


def test_identical_seeds_give_identical_rollouts(lime):
    runs = []
    for _ in range(2):
        env = twin.make_env(lime)
        obs, _ = env.reset(seed=11)
        trace = [obs]
        for k in range(12):
            obs, r, *_ = env.step(k % 3)
            trace.append(np.append(obs, r))
        runs.append(np.concatenate(trace))
    np.testing.assert_array_equal(runs[0], runs[1])
    other = twin.make_env(lime)
    assert not np.array_equal(other.reset(seed=12)[0], runs[0][: len(obs)])


def test_vec_env_copies_match_single_envs(lime):
    n, seed = 3, 40
    venv = twin.make_vec_env(lime, n, seed=seed)
    vobs = venv.reset()
    envs = [twin.make_env(lime) for _ in range(n)]
    sobs = np.stack([e.reset(seed=seed + i)[0] for i, e in enumerate(envs)])
    np.testing.assert_allclose(vobs, sobs, rtol=1e-6, atol=1e-7)
    rng = np.random.default_rng(0)
    for _ in range(10):
        a = rng.integers(0, 3, n)
        vobs, vrew, _, infos = venv.step(a)
        steps = [e.step(int(a[i])) for i, e in enumerate(envs)]
        np.testing.assert_allclose(vobs, np.stack([s[0] for s in steps]), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(vrew, [s[1] for s in steps], rtol=1e-5, atol=1e-9)
        for i in range(n):
            assert infos[i]["sim_time_s"] == steps[i][4]["sim_time_s"]
    st = venv.get_state(1)
    np.testing.assert_allclose(st.r_BN_N, envs[1].unwrapped.state.r_BN_N, rtol=1e-9)


def test_vec_env_auto_resets_with_terminal_observation(lime):
    venv = twin.make_vec_env(lime, 2, seed=0, duration_s=900.0)
    venv.reset()
    for _ in range(2):
        _, _, done, infos = venv.step(np.zeros(2, dtype=int))
        assert not done.any()
    obs, _, done, infos = venv.step(np.zeros(2, dtype=int))
    assert done.all()
    assert all(i["TimeLimit.truncated"] for i in infos)
    assert infos[0]["terminal_observation"].shape == obs[0].shape
    assert venv.get_state(0).sim_time_s == 0.0


def test_info_keys_and_time(lime):
    env = twin.make_env(lime, seed=0)
    _, _, _, _, info = env.step(0)
    for key in ("sim_time_s", "failure", "eclipse", "battery_charge_fraction",
                "max_wheel_speed_fraction", "reward/survival"):
        assert key in info
    assert info["sim_time_s"] == lime.episode.decision_interval
    assert info["failure"] is None


def test_always_charge_saturates_the_wheels(lime):
    # Sun-pointing holds against the constant disturbance torque: the wheels absorb it until
    # one reaches its limit, and the step that fires says so.
    env = twin.make_env(lime, seed=1)
    for _ in range(500):
        _, reward, term, trunc, info = env.step(lime.action_spec.index("charge"))
        if term:
            break
    assert term and not trunc
    assert info["failure"] == "wheel_speed_limit"
    assert info["max_wheel_speed_fraction"] >= 1.0
    assert reward < -1.0


def test_drift_applies_no_wheel_torque(lime):
    # Flight software off: each wheel keeps its absolute spin; its speed relative to the body
    # moves only by -g . d(omega) (Basilisk keeps the last torque command; we must not).
    env = twin.make_env(lime, seed=2)
    env.step(lime.action_spec.index("charge"))
    s0 = env.unwrapped.state
    env.step(lime.action_spec.index("drift"))
    s1 = env.unwrapped.state
    axes = np.array([w.axis_B for w in lime.reaction_wheels])
    expected = s0.wheel_speeds - axes @ (s1.omega_BN_B - s0.omega_BN_B)
    np.testing.assert_allclose(s1.wheel_speeds, expected, rtol=1e-9, atol=1e-9)


def test_drift_conserves_angular_momentum_without_torques(lime_path):
    m = load_mission(lime_path, ["disturbances.constant_torque_B='[0, 0, 0] N*m'",
                                 "disturbances.gravity_gradient=false",
                                 "disturbances.residual_dipole=false"])
    env = twin.make_env(m, seed=5)

    def h_N(s):
        J = np.diag(m.spacecraft.inertia_B)
        G = np.array([w.axis_B for w in m.reaction_wheels]).T * [w.inertia for w in m.reaction_wheels]
        return s.BN.T @ (J * s.omega_BN_B + G @ s.wheel_speeds)

    def energy(s):
        return 0.5 * s.omega_BN_B @ (np.diag(m.spacecraft.inertia_B) * s.omega_BN_B)

    s0 = env.unwrapped.state
    h0, e0 = h_N(s0), energy(s0)
    for _ in range(5):
        env.step(0)
    s1 = env.unwrapped.state
    # The frozen-momentum splits keep the body's kinetic energy exactly and H_N to a few 1e-3 over 25 min.
    assert energy(s1) == pytest.approx(e0, rel=1e-9)
    np.testing.assert_allclose(h_N(s1), h0, rtol=0, atol=3e-3 * np.linalg.norm(h0))
    assert not np.allclose(s1.sigma_BN, s0.sigma_BN)  # it did move


def test_desaturate_dumps_wheel_momentum(lime):
    env = twin.make_env(lime, seed=4)
    env.step(lime.action_spec.index("desaturate"))
    f0 = np.abs(env.unwrapped.state.wheel_speed_fraction).max()
    for _ in range(10):
        _, _, _, _, info = env.step(lime.action_spec.index("desaturate"))
    assert np.abs(env.unwrapped.state.wheel_speed_fraction).max() < 0.5 * f0
    assert info["magnetorquer_energy_J"] > 0.0


def test_baselines_evaluate_counts_failures(lime):
    s = evaluate(lime, constant_policy(lime, "charge"), episodes=3, seed=0, duration_s=86400.0)
    assert s.survival_rate == 0.0 and s.failures["wheel_speed_limit"] == 3
    assert 0 < s.mean_time_alive_days < 1
    rule = rule_based_policy(lime)
    env = twin.make_env(lime, seed=0)
    assert rule(env.unwrapped.state, {}) in range(len(lime.actions))


@pytest.mark.parametrize("name", ["lime", "sixu", "reference_3u"])
def test_every_mission_builds_a_twin_that_steps(name):
    from tests.conftest import MISSIONS

    path = MISSIONS / f"{name}.yaml"
    if not path.exists():
        pytest.skip(f"{path} not present")
    m = load_mission(path)
    env = twin.make_env(m, seed=0, duration_s=3 * float(m.episode.decision_interval))
    for a in range(len(m.actions)):
        obs, _, term, trunc, info = env.step(a)
        assert obs.shape == (m.observation_spec.size,) and np.all(np.isfinite(obs))
        if term or trunc:
            break


def test_high_fidelity_runs_and_agrees_in_kind(lime_path):
    m = load_mission(lime_path, ["twin.fidelity=high", "episode.decision_interval='60 s'"])
    env = twin.make_env(m, seed=3)
    s0 = env.unwrapped.state
    for _ in range(3):
        _, _, term, _, info = env.step(m.action_spec.index("charge"))
    s = env.unwrapped.state
    panel = np.array(m.solar_panels[0].normal_B)
    assert not term
    # Three minutes of Sun pointing under MRP feedback bring the panel toward the Sun.
    assert panel @ s.sun_B > panel @ s0.sun_B or panel @ s.sun_B > 0.9


def test_sun_sensor_reads_zero_in_umbra_and_the_sun_direction_when_sunlit(lime):
    """sun_B is what a coarse sun sensor reports: the body-frame unit Sun vector, or 0 in shadow."""
    from twin.observation import feature_extractors
    from twin.plant import Plant
    from twin.state import BatchState

    plant = Plant.from_mission(lime)
    b = BatchState.zeros(2, plant.n_wheels)
    c, s = np.cos(0.3), np.sin(0.3)
    b.BN[:] = [[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]]  # 0.3 rad about z
    b.sun_N[:] = [0.6, 0.8, 0.0]
    b.sunlit[:] = [1.0, 0.0]
    sun_B = feature_extractors(plant)["sun_B"](b)
    np.testing.assert_allclose(sun_B[0], [0.6 * c + 0.8 * s, -0.6 * s + 0.8 * c, 0.0], atol=1e-12)
    np.testing.assert_array_equal(sun_B[1], np.zeros(3))


def test_sixu_observes_its_sun_sensor_through_an_orbit(lime_path):
    m = load_mission(lime_path.parent / "sixu.yaml")
    env = twin.make_env(m, seed=5, duration_s=0.2 * 86400.0)
    obs, _ = env.reset(seed=5)
    sl = m.observation_spec.feature_slice("sun_B")
    seen = {True: 0, False: 0}
    for _ in range(200):
        obs, _, term, trunc, info = env.step(m.action_spec.index("charge"))
        norm = np.linalg.norm(obs[sl])
        if info["eclipse"]:
            assert norm == 0.0
        else:
            assert norm == pytest.approx(1.0, abs=1e-5)
            np.testing.assert_allclose(obs[sl], env.unwrapped.state.sun_B, atol=1e-5)
        seen[info["eclipse"]] += 1
        if term or trunc:
            break
    assert seen[True] > 0 and seen[False] > 0


def test_action_masks_follow_the_declared_preconditions(lime_path):
    from dataclasses import replace

    from schemas.loader import load_mission
    from twin.env import CubeSatEnv

    mission = load_mission(lime_path, ["actions.1.requires={min_battery: 0.5}",
                                       "battery.initial_charge={low: 0.3, high: 0.3}"])
    env = CubeSatEnv(mission, 3600.0)
    env.reset(seed=0)
    assert env.action_masks().tolist() == [True, False, True]
    obs = env.set_state(replace(env.state, battery_charge_J=env.core.plant.capacity_J))
    assert obs[mission.observation_spec.index("battery_charge_fraction")] == 1.0
    assert env.action_masks().tolist() == [True, True, True]
