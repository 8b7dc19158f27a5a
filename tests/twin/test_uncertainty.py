"""Randomised physics (``uncertainty:``): drawn per copy at reset from the copy's seed, read by
every engine (native fast and high, numpy and compiled, Basilisk), faults at known times, and
sensor errors on the telemetry columns that the translator turns into the twin's own noisy
observation."""

from __future__ import annotations

import numpy as np
import pytest

from schemas.errors import ConfigError
from schemas.loader import load_mission
from tests.conftest import MISSIONS
from twin.core import TwinCore

ALL = [
    'uncertainty.inertia={normal: {mean: 1.0, std: 0.2}}',
    'uncertainty.panel_efficiency={uniform: {low: 0.5, high: 1.0}}',
    'uncertainty.battery_capacity={uniform: {low: 0.5, high: 0.8}}',
    'uncertainty.battery_resistance={uniform: {low: 1.0, high: 2.0}}',
    'uncertainty.residual_dipole={normal: {mean: "0 A*m**2", std: "0.01 A*m**2"}}',
    'uncertainty.disturbance_torque={uniform: {low: 0.5, high: 2.0}}',
    'uncertainty.panel_degradation={uniform: {low: "0 1/day", high: "0.05 1/day"}}',
    'uncertainty.faults.wheel_stops={within: "1 day"}',
    'uncertainty.faults.rod_fails={within: "1 day"}',
    'uncertainty.sensors={RW1_SPEED: {noise: "5 rpm", bias: {normal: {mean: "0 rpm", std: "20 rpm"}}}}',
]
DRAWN = ("inertia", "constant_torque", "residual_dipole", "panel_gain0", "degradation",
         "capacity_J", "resistance_scale", "wheel_fault_s", "wheel_fault", "rod_fault_s",
         "rod_fault")
#: Engine variants: (fidelity, compiled kernel).
NATIVE = [("fast", False), ("fast", True), ("high", False), ("high", True)]


def core_of(mission, n=2, seed=10, kernel=True, duration_s=86400.0):
    core = TwinCore(mission, n, duration_s)
    core.engine.use_kernel = kernel and core.engine.use_kernel
    if kernel and not core.engine.use_kernel:
        pytest.skip("numba is not installed: no compiled kernel")
    for i in range(n):
        core.seed(i, seed + i)
    return core


def rollout(core, actions):
    obs = [core.reset(np.arange(core.n))]
    for a in actions:
        obs.append(core.step(np.full(core.n, a)).obs)
    s = core.engine.state
    return np.array(obs), s.charge_J.copy(), s.wheel_speeds.copy(), s.omega_B.copy()


# ------------------------------------------------------------------------------- empty section
def test_an_empty_section_draws_nothing():
    lime = load_mission(MISSIONS / "lime.yaml")
    core = core_of(lime, kernel=False)
    assert core.engine.perturbation is None and core.sensors is None
    before = [rng.bit_generator.state for rng in core.rngs]
    core.reset(np.arange(2))
    # the same draws as the engine's own reset makes: replay them on fresh generators
    fresh = [np.random.default_rng(10 + i) for i in range(2)]
    core.engine.reset(np.arange(2), fresh)
    assert [r.bit_generator.state for r in fresh] == [r.bit_generator.state for r in core.rngs]
    assert before != [r.bit_generator.state for r in core.rngs]


@pytest.mark.parametrize(("fidelity", "kernel"), NATIVE)
def test_a_section_that_draws_the_declared_values_flies_the_declared_craft(fidelity, kernel):
    """Every per-copy array in place of the plant's, all at the plant's values: the same
    rollout (the numpy path forms the panel sum in another order, so within rounding)."""
    base = [f"twin.fidelity={fidelity}"]
    same = ['uncertainty.panel_efficiency={uniform: {low: 1.0, high: 1.0}}',
            'uncertainty.battery_capacity={normal: {mean: 1.0, std: 0.0}}',
            'uncertainty.residual_dipole={normal: {mean: "0 A*m**2", std: "0 A*m**2"}}',
            'uncertainty.disturbance_torque={uniform: {low: 1.0, high: 1.0}}',
            'uncertainty.faults.wheel_stops={at: "1 day", probability: 0.0}']
    steps = [1, 2, 0] if fidelity == "high" else [1, 2, 0, 1, 1, 2, 0, 0]
    nominal = rollout(core_of(load_mission(MISSIONS / "lime.yaml", base), kernel=kernel), steps)
    core = core_of(load_mission(MISSIONS / "lime.yaml", base + same), kernel=kernel)
    drawn = rollout(core, steps)
    assert core.engine.perturbation is not None
    for a, b in zip(nominal, drawn, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9)


# ------------------------------------------------------------------------------ reproducibility
def test_draws_are_reproducible_from_the_seed():
    mission = load_mission(MISSIONS / "lime.yaml", ALL)
    a, b, c = (core_of(mission, n=3, seed=s, kernel=False) for s in (4, 4, 5))
    for core in (a, b, c):
        core.reset(np.arange(3))
    pa, pb, pc = (core.engine.perturbation for core in (a, b, c))
    for name in DRAWN:
        np.testing.assert_array_equal(getattr(pa, name), getattr(pb, name), err_msg=name)
    np.testing.assert_array_equal(a.sensors.bias, b.sensors.bias)
    assert not np.array_equal(pa.inertia, pc.inertia)
    assert not np.array_equal(pa.capacity_J, pc.capacity_J)
    assert len(set(pa.capacity_J)) == 3  # each copy its own spacecraft
    # a copy seeded s + i draws what a single env seeded s + i draws, and a new episode
    # draws a new spacecraft
    single = core_of(mission, n=1, seed=5, kernel=False)
    single.reset(np.array([0]))
    for name in DRAWN:
        np.testing.assert_array_equal(getattr(single.engine.perturbation, name)[0],
                                      getattr(pa, name)[1], err_msg=name)
    first = pa.inertia[0].copy()
    a.reset(np.array([0]))
    assert not np.array_equal(first, pa.inertia[0])


# ---------------------------------------------------------------------------- every engine
def respected(mission_overrides, engine="native", fidelity="fast", kernel=False, steps=3):
    """A drifting then charging copy's charge and body rate change, nominal and drawn."""
    base = ["battery.initial_charge={low: 0.5, high: 0.5}", "twin.random_start=false",
            "episode.initial.random_orbit_phase=false", f"twin.engine={engine}",
            f"twin.fidelity={fidelity}"]
    out = []
    for extra in ([], mission_overrides):
        core = core_of(load_mission(MISSIONS / "lime.yaml", base + extra), n=1, seed=3,
                       kernel=kernel and engine == "native")
        core.reset(np.array([0]))
        s = core.engine.state
        assert s.sunlit[0] > 0.5  # the test needs sunlight to charge in
        start, omega0 = float(s.charge_J[0]), s.omega_B[0].copy()
        core.step(np.array([0]))  # drift: the disturbances alone turn the body
        d_omega = s.omega_B[0] - omega0
        for _ in range(steps):
            core.step(np.array([1]))  # charge
        out.append((start, float(s.charge_J[0]), d_omega, core.plant.capacity_J))
    return out


DRAWS = ['uncertainty.battery_capacity={uniform: {low: 0.5, high: 0.5}}',
         'uncertainty.panel_efficiency={uniform: {low: 0.0, high: 0.0}}',
         'uncertainty.residual_dipole={uniform: {low: "0.5 A*m**2", high: "0.5 A*m**2"}}']


def check_respected(result):
    (start0, end0, dw0, cap), (start1, end1, dw1, _) = result
    assert start0 == pytest.approx(0.5 * cap) and start1 == pytest.approx(0.25 * cap)
    assert end0 > start0  # the declared panels charge
    assert end1 < start1  # panels with no efficiency do not
    # a 0.5 A*m**2 dipole in a ~30 uT field turns the body far more than the declared one
    assert np.linalg.norm(dw1 - dw0) > 5 * np.linalg.norm(dw0)
    return dw1 - dw0


@pytest.mark.parametrize(("fidelity", "kernel"), NATIVE)
def test_every_native_path_flies_the_drawn_craft(fidelity, kernel):
    check_respected(respected(DRAWS, fidelity=fidelity, kernel=kernel, steps=2))


@pytest.mark.slow
def test_the_basilisk_engine_flies_the_drawn_craft():
    pytest.importorskip("Basilisk")
    bsk = check_respected(respected(DRAWS, engine="basilisk", fidelity="high", steps=1))
    native = check_respected(respected(DRAWS, fidelity="high", kernel=True, steps=1))
    # the same drawn dipole turns both engines' bodies alike (their drifts differ a little)
    assert np.linalg.norm(bsk - native) < 0.05 * np.linalg.norm(native)


def test_the_basilisk_engine_refuses_faults():
    pytest.importorskip("Basilisk")
    mission = load_mission(MISSIONS / "lime.yaml", [
        "twin.engine=basilisk", 'uncertainty.faults.rod_fails={at: "1 h"}'])
    with pytest.raises(ConfigError, match=r"uncertainty\.faults\.rod_fails: engine 'basilisk' "
                                          "does not model actuator faults"):
        TwinCore(mission, 1, 3600.0)


# ---------------------------------------------------------------------------------- faults
FAULT_BASE = ["episode.initial.wheel_speed_fraction={low: 0.3, high: 0.3}",
              "battery.initial_charge={low: 0.6, high: 0.6}"]
STOP_X = 'uncertainty.faults.wheel_stops={at: "600 s", wheel: rw_x}'


@pytest.mark.parametrize("kernel", [False, True])
def test_a_wheel_stopped_at_a_known_time_fails_the_episode_when_the_policy_ignores_it(kernel):
    """lime charging all along (the policy ignores the fault): with rw_x seized at 600 s the
    body cannot hold its panel on the Sun and the battery runs out within 2.8 h; the same
    seed with working wheels flies the whole horizon."""
    results = {}
    for fault in (False, True):
        mission = load_mission(MISSIONS / "lime.yaml", FAULT_BASE + ([STOP_X] if fault else []))
        core = core_of(mission, n=1, seed=1, kernel=kernel, duration_s=10_000.0)
        core.reset(np.array([0]))
        speeds, failure = [], None
        for _ in range(core.max_steps):
            b = core.step(np.array([1]))
            speeds.append(core.engine.state.wheel_speeds[0, 0])
            if b.terminated[0]:
                failure = (core.failure_names[b.outcome.failure[0]], b.outcome.failure_time_s[0])
                break
        results[fault] = (speeds, failure, b.truncated[0])
    speeds, failure, truncated = results[False]
    assert failure is None and truncated
    speeds, failure, _ = results[True]
    # decisions every 300 s: the fault acts from the interval starting at 600 s
    assert speeds[0] != 0.0 and speeds[1] != 0.0 and all(x == 0.0 for x in speeds[2:])
    assert failure[0] == "battery_depleted" and 600.0 < failure[1] < 10_000.0


@pytest.mark.parametrize("kernel", [False, True])
def test_a_seized_wheel_hands_its_momentum_to_the_body_on_the_high_fidelity(kernel):
    mission = load_mission(MISSIONS / "lime.yaml", FAULT_BASE + [
        "twin.fidelity=high", 'uncertainty.faults.wheel_stops={at: "0 s", wheel: rw_y}'])
    core = core_of(mission, n=1, seed=2, kernel=kernel)
    core.reset(np.array([0]))
    p, s = core.plant, core.engine.state
    J = core.engine.perturbation.inertia[0]
    h0 = J * s.omega_B[0] + s.wheel_speeds[0] @ p.wheel_matrix.T
    core.engine._apply_faults()
    h1 = J * s.omega_B[0] + s.wheel_speeds[0] @ p.wheel_matrix.T
    np.testing.assert_allclose(h1, h0, rtol=0, atol=1e-15)  # the seizure conserves momentum
    assert s.wheel_speeds[0, 1] == 0.0
    core.step(np.array([1]))
    assert s.wheel_speeds[0, 1] == 0.0  # and the wheel stays stopped under control


@pytest.mark.parametrize(("fidelity", "kernel"), [("fast", True), ("high", True)])
def test_a_failed_rod_gives_no_dipole(fidelity, kernel):
    energy = []
    for extra in ([], ['uncertainty.faults.rod_fails={at: "0 s", rod: mtq_x}']):
        mission = load_mission(MISSIONS / "lime.yaml", [f"twin.fidelity={fidelity}", *extra])
        core = core_of(mission, n=1, seed=2, kernel=kernel)
        core.reset(np.array([0]))
        energy.append(core.step(np.array([2])).outcome.magnetorquer_energy_J[0])
    assert 0.0 < energy[1] < energy[0]


# --------------------------------------------------------------------------------- sensors
SENSORS = ('uncertainty.sensors={'
           'RW1_SPEED: {noise: "20 rpm", bias: {normal: {mean: "0 rpm", std: "50 rpm"}}}, '
           'ADCS_RATE_Y: {noise: "0.05 deg/s"}, GPS_POS_X: {bias: {uniform: {low: "1 km", high: "2 km"}}}, '
           'EPS_BATT_V: {noise: "0.02 V", bias: {normal: {mean: "0 V", std: "0.05 V"}}}, '
           'EPS_BATT_I: {noise: "20 mA"}, ADCS_EST_PITCH: {noise: "0.5 deg"}}')


def test_sensor_errors_act_on_the_observation_as_the_columns_would():
    """Noisy columns written by the telemetry writer, translated onboard, give the twin's own
    noisy observation; without the errors, the declared observation."""
    from flight_bundle.translator import Translator
    from pipeline.telemetry_writer import telemetry_record

    mission = load_mission(MISSIONS / "lime.yaml", [
        SENSORS, "uncertainty.battery_resistance={uniform: {low: 2.0, high: 3.0}}",
        "uncertainty.battery_capacity={uniform: {low: 0.7, high: 0.8}}"])
    clean = load_mission(MISSIONS / "lime.yaml")
    core, truth = core_of(mission, n=1, seed=6, kernel=False), core_of(clean, n=1, seed=6, kernel=False)
    translator = Translator(mission.translator_config, mission.observation_spec)
    cfg = mission.translator_config
    names = mission.observation_spec.names
    obs, ref = core.reset(np.array([0])), truth.reset(np.array([0]))
    diffs = []
    for a in (1, 1, 0, 2, 1):
        state = core.state(0)
        errors = core.sensors.column_errors(core.sensor_errors[0])
        pert = core.engine.perturbation
        record = telemetry_record(state, mission, cfg, errors, float(pert.resistance_scale[0]),
                                  float(pert.capacity_J[0]))
        got = translator.translate(record).observation
        np.testing.assert_allclose(got, obs[0], rtol=0, atol=2e-6, err_msg=str(names))
        assert record["RW1_SPEED"] != telemetry_record(state, mission, cfg)["RW1_SPEED"]
        diffs.append(obs[0] - ref[0])
        obs, ref = core.step(np.array([a])).obs, truth.step(np.array([a])).obs
    diffs = np.array(diffs)
    # the erred columns move their features; the others stay the declared ones
    moved = {n for n, d in zip(names, np.abs(diffs).max(axis=0), strict=True) if d > 1e-6}
    assert moved == {"wheel_speed_fraction[0]", "omega_BN_B[1]", "r_BN_N[0]",
                     "battery_charge_fraction", "sigma_BN[0]", "sigma_BN[1]", "sigma_BN[2]"}
    # a bias holds for the episode: the position's error is the same at every reading
    r0 = diffs[:, names.index("r_BN_N[0]")] * mission.observation_spec.components[
        names.index("r_BN_N[0]")].scale
    assert np.all((r0 > 999.0) & (r0 < 2001.0)) and np.ptp(r0) < 1.0


def test_a_faded_cells_voltage_reads_as_its_true_state_of_charge():
    """The voltage follows charge over the drawn capacity; the translator inverts it with the
    declared curve, so a voltage-sourced charge fraction is the faded cell's own, not the
    charge over the declared capacity."""
    mission = load_mission(MISSIONS / "lime.yaml", [
        "uncertainty.battery_capacity={uniform: {low: 0.6, high: 0.6}}",
        "uncertainty.sensors={EPS_BATT_V: {noise: 0 V}}"])
    core = core_of(mission, n=1, seed=3, kernel=False)
    obs = core.reset(np.array([0]))
    for _ in range(3):
        obs = core.step(np.array([0])).obs
    i = mission.observation_spec.names.index("battery_charge_fraction")
    charge = core.engine.state.charge_J[0]
    true = charge / core.engine.perturbation.capacity_J[0]
    declared = charge / core.engine.plant.capacity_J
    assert abs(obs[0, i] - true) < 0.01 and abs(true - declared) > 0.1


def test_sensor_noise_has_the_declared_spread():
    mission = load_mission(MISSIONS / "lime.yaml", ['uncertainty.sensors={ADCS_RATE_Z: {noise: "0.1 deg/s"}}'])
    core = core_of(mission, n=200, seed=0, kernel=False)
    obs = core.reset(np.arange(200))
    i = mission.observation_spec.names.index("omega_BN_B[2]")
    scale = mission.observation_spec.components[i].scale
    err = obs[:, i] * scale - core.engine.state.omega_B[:, 2]
    assert np.std(err) == pytest.approx(np.radians(0.1), rel=0.15)
    assert abs(np.mean(err)) < 4 * np.radians(0.1) / np.sqrt(200)
