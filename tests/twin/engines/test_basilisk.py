"""The Basilisk engine: offline build, reference traces, the twin's interface, gateway zeroing.

Every test needs the optional ``basilisk`` extra (PyPI ``bsk``) and skips without it.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("Basilisk")

from schemas.loader import load_mission  # noqa: E402

ROOT = Path(__file__).resolve().parents[3]
#: The Basilisk (BSK-RL) reference traces (see its README.md).
REF = ROOT / "tests" / "data" / "basilisk"
LIME = ROOT / "missions" / "lime.yaml"

REFERENCE_YAML = """
name: reference_3u
spacecraft:
  mass: "4 kg"
  dimensions: "[0.1, 0.1, 0.34] m"
  inertia: "[0.006666666666666668, 0.04186666666666667, 0.04186666666666667] kg*m**2"
solar_panels:
  - {name: minus_z, area: "0.06 m**2", efficiency: 0.28, normal_B: [0, 0, -1]}
reaction_wheels:
  - {name: rw_x, axis_B: [1, 0, 0], inertia: "1.6e-5 kg*m**2", max_speed: "6000 rpm",
     max_torque: "1 mN*m", base_power: "0.2 W", efficiency: 0.5}
  - {name: rw_y, axis_B: [0, 1, 0], inertia: "1.6e-5 kg*m**2", max_speed: "6000 rpm",
     max_torque: "1 mN*m", base_power: "0.2 W", efficiency: 0.5}
  - {name: rw_z, axis_B: [0, 0, 1], inertia: "1.6e-5 kg*m**2", max_speed: "6000 rpm",
     max_torque: "1 mN*m", base_power: "0.2 W", efficiency: 0.5}
magnetorquers:
  - {name: mtq_x, axis_B: [1, 0, 0], max_dipole: "0.2 A*m**2", power: "0 W"}
  - {name: mtq_y, axis_B: [0, 1, 0], max_dipole: "0.2 A*m**2", power: "0 W"}
  - {name: mtq_z, axis_B: [0, 0, 1], max_dipole: "0.2 A*m**2", power: "0 W"}
# BSK-RL's simpleBattery has no charger: a CC-CV limit the cell never reaches reproduces it
battery: {capacity: "20 W*h", initial_charge: {low: 0.5, high: 0.5}, charge_voltage: "1000 V"}
loads: {base: "5 W", adcs: "0 W", payload: "0 W", desaturation: "1.5 W"}
orbit: {epoch: "2021-03-20T12:00:00Z", semi_major_axis: "6871 km", inclination: "51.6 deg"}
control: {K: "1e-4 N*m", P: "2e-3 N*m*s", max_slew_rate: "1 deg/s", desat_gain: "0.003 1/s"}
disturbances:
  constant_torque_B: "[1e-6, -5e-7, 8e-7] N*m"
  gravity_gradient: false
  residual_dipole: false
actions:
  - {name: drift, kind: drift}
  - {name: charge, kind: charge}
  - {name: desaturate, kind: desaturate, pointing: sun}
episode: {decision_interval: "60 s", duration: "1 day"}
telemetry:
  columns:
    TIME_S: {quantity: time, unit: s, feeds: time}
"""


def reference_mission(tmp_path: Path):
    """The reference CubeSat of ``tests/data/basilisk`` as a mission (schema-validated)."""
    lime_telemetry = LIME.read_text().split("telemetry:")[1].split("\ntrain:")[0]
    text = REFERENCE_YAML.split("telemetry:")[0] + "telemetry:" + lime_telemetry
    path = tmp_path / "reference_3u.yaml"
    path.write_text(text)
    return load_mission(path)


def reference_sim(tmp_path: Path):
    """A BasiliskSim in the reference's initial state, with the reference's mu and field."""
    from twin.engines.basilisk.sim import BasiliskSim, DipoleField, InitialState

    params = json.loads((REF / "params_cubesat3u.json").read_text())
    start = params["initial_state"]
    mission = reference_mission(tmp_path)
    init = InitialState(
        epoch=mission.orbit.epoch_utc,
        r_BN_N=np.array(start["r_BN_N_m"]),
        v_BN_N=np.array(start["v_BN_N_m_s"]),
        sigma_BN=np.array(start["sigma_BN"]),
        omega_BN_B=np.array(start["omega_BN_B"]),
        wheel_speeds=np.array(start["wheel_speeds_rad_s"]),
        battery_charge_J=start["battery_charge_Ws"],
    )
    # BSK-RL's centred dipole (simSetPlanetEnvironment's Earth values) and mu.
    field = DipoleField(g10=-30926.0e-9, g11=-2318.0e-9, h11=5817.0e-9, radius_m=6371.2e3)
    return BasiliskSim(mission, init, mu=params["sat_args"]["mu"], field=field)


def run_trace(tmp_path: Path, name: str, action: int):
    polars = pytest.importorskip("polars")
    ref = polars.read_csv(REF / name)
    sim = reference_sim(tmp_path)
    rows = []
    for _ in range(1, ref.height):
        sim.apply(action)
        sim.run(60.0)
        rows.append(sim.read())
    ref = ref[1:]
    wheels = np.array([r["wheel_speeds"] for r in rows])
    ref_wheels = ref.select([f"wheel_speed_{i}_rad_s" for i in (1, 2, 3)]).to_numpy()
    battery = np.array([r["battery_charge_J"] for r in rows]) / 72000.0
    shadow = np.array([r["shadow_factor"] for r in rows])
    sigma = np.array([r["sigma_BN"] for r in rows])
    return {
        "wheel_frac": np.abs(wheels - ref_wheels).max() / (6000 * 2 * np.pi / 60),
        "battery": np.abs(battery - ref["battery_charge_fraction"].to_numpy()).max(),
        "eclipse_mismatch": int(np.sum((shadow < 0.5) != (ref["shadow_factor"].to_numpy() < 0.5))),
        "sigma": np.abs(sigma - ref.select(["sigma_1", "sigma_2", "sigma_3"]).to_numpy()).max(),
    }


@pytest.mark.slow
def test_drift_matches_bsk_rl_trace(tmp_path):
    err = run_trace(tmp_path, "cubesat3u_drift_30_60s.csv", action=0)
    # Same integrator, same torques: the free drift agrees to round-off.
    assert err["wheel_frac"] < 1e-9
    assert err["sigma"] < 1e-9
    assert err["battery"] < 2e-4  # low-precision Sun vs SPICE in the panel's grazing light
    assert err["eclipse_mismatch"] == 0


@pytest.mark.slow
def test_charge_and_desaturate_follow_bsk_rl_traces(tmp_path):
    for name, action in (("cubesat3u_charge_30_60s.csv", 1), ("cubesat3u_mtb_desat_60s.csv", 2)):
        err = run_trace(tmp_path, name, action)
        assert err["wheel_frac"] < 0.01, name
        assert err["battery"] < 1e-3, name
        assert err["eclipse_mismatch"] == 0, name


def test_sun_elements_point_at_the_equinox_sun():
    """2021-03-20 12:00 UTC is 2.4 h after the March equinox: the Sun sits on the equator,
    its J2000 right ascension -0.19 deg (of-date longitude +0.1 deg less 0.30 deg precession)."""
    from datetime import UTC, datetime

    from schemas.orbit import MU_EARTH
    from twin.engines.basilisk.sim import elements_to_rv, sun_elements

    el = sun_elements(datetime(2021, 3, 20, 12, tzinfo=UTC))
    r, _ = elements_to_rv(MU_EARTH, {"a": el["a"], "e": el["e"], "i": el["i"],
                                     "raan": el["Omega"], "argp": el["omega"], "nu": el["f"]})
    ra = np.degrees(np.arctan2(r[1], r[0]))
    dec = np.degrees(np.arcsin(r[2] / np.linalg.norm(r)))
    assert ra == pytest.approx(-0.19, abs=0.02)
    assert dec == pytest.approx(-0.08, abs=0.02)
    # Almanac distance 1.00014 - 0.01671 cos g - 0.00014 cos 2g = 0.9960 AU (g = 75.7 deg).
    assert np.linalg.norm(r) == pytest.approx(0.9960 * 1.495978707e11, rel=2e-4)


def test_drift_after_charge_applies_no_wheel_torque(tmp_path):
    sim = reference_sim(tmp_path)
    sim.apply(1)
    sim.run(120.0)
    assert np.abs(sim.read()["wheel_torque_cmd"]).max() > 1e-7  # charging commands torque
    sim.apply(0)
    sim.run(60.0)
    assert np.all(sim.read()["wheel_torque_cmd"] == 0.0)  # the gateway was zeroed


def test_make_env_basilisk_has_the_native_spaces_and_info():
    import twin

    native = twin.make_env(load_mission(LIME), seed=5)
    bsk = twin.make_env(load_mission(LIME, ["twin.engine=basilisk"]), seed=5)
    assert bsk.observation_space == native.observation_space
    assert bsk.action_space == native.action_space
    obs_n, _ = native.reset(seed=5)
    obs_b, _ = bsk.reset(seed=5)
    # The same draw: position, velocity, battery and wheels agree at reset.
    spec = load_mission(LIME).observation_spec
    for feature in ("r_BN_N", "v_BN_N", "battery_charge_fraction", "wheel_speed_fraction"):
        sl = spec.feature_slice(feature)
        np.testing.assert_allclose(obs_b[sl], obs_n[sl], atol=1e-6, err_msg=feature)
    _, r_n, _, _, info_n = native.step(1)
    _, r_b, term, trunc, info_b = bsk.step(1)
    assert set(info_b) == set(info_n)
    assert not term and not trunc
    assert r_b == pytest.approx(r_n, rel=0.2)


def test_same_seed_same_rollout():
    import twin

    mission = load_mission(LIME, ["twin.engine=basilisk"])
    runs = []
    for _ in range(2):
        env = twin.make_env(mission, seed=11)
        runs.append([env.step(a)[0] for a in (1, 2, 0)])
    np.testing.assert_array_equal(np.array(runs[0]), np.array(runs[1]))


def test_missing_extra_is_a_config_error(monkeypatch):
    import builtins

    from schemas.errors import ConfigError
    from twin.engines.basilisk.engine import require_basilisk

    real = builtins.__import__

    def no_basilisk(name, *args, **kwargs):
        if name == "Basilisk" or name.startswith("Basilisk."):
            raise ImportError("No module named 'Basilisk'")
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_basilisk)
    with pytest.raises(ConfigError, match=r"pip install -e \"\.\[basilisk\]\""):
        require_basilisk()


@pytest.mark.slow
def test_runs_with_no_network_and_no_support_data(tmp_path):
    """A fresh interpreter with every socket refused and an empty support-data cache."""
    cache = tmp_path / "bsk-cache"
    cache.mkdir()
    code = textwrap.dedent(
        f"""
        import socket
        def refuse(*a, **k):
            raise OSError("network disabled by the test")
        socket.socket.connect = refuse
        socket.socket.connect_ex = refuse
        socket.create_connection = refuse
        socket.getaddrinfo = refuse
        import twin
        from schemas.loader import load_mission
        env = twin.make_env(load_mission({str(LIME)!r}, ["twin.engine=basilisk"]), seed=1)
        for a in (1, 2, 0, 1):
            obs, reward, term, trunc, info = env.step(a)
        print("OK", info["sim_time_s"])
        """
    )
    env = {**os.environ, "BSK_SUPPORT_DATA_CACHE": str(cache), "HOME": str(tmp_path),
           "XDG_CACHE_HOME": str(tmp_path / "xdg")}
    done = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "OK 1200.0" in done.stdout
    assert list(cache.iterdir()) == []


# ------------------------------------------------------------- issue 24: order, start, orbit
THRUSTERS = (
    'thrusters=[{name: t1, position_B: ["0.1 m", "0 m", "0 m"], direction_B: [0, 1, 0], '
    'max_thrust: "1 mN", power: "2 W"}]'
)


def _engines(overrides: list[str], seed: int):
    """A native and a Basilisk engine of lime, reset from the same seed."""
    from twin.engines import make_engine

    out = []
    for engine in ("native", "basilisk"):
        mission = load_mission(LIME, [*overrides, f"twin.engine={engine}"])
        e = make_engine(mission, 1, 86400.0)
        e.reset(np.array([0]), [np.random.default_rng(seed)])
        out.append(e)
    return out


def _assert_same_environment(native, bsk):
    n, b = native.state, bsk.state
    np.testing.assert_allclose(b.r_N[0], n.r_N[0], atol=1e-3)
    assert b.sunlit[0] == n.sunlit[0]  # full Sun or umbra, not the unwritten message's 0
    assert float(b.sun_N[0] @ n.sun_N[0]) > 1 - 1e-6  # the Sun, not the Earth's centre
    np.testing.assert_allclose(b.B_N[0], n.B_N[0], rtol=1e-3, atol=1e-9)  # the same dipole


def test_first_observation_is_complete_after_reset_and_set_state():
    from twin.state import sat_state

    # Seed 3 starts lime in the umbra, seed 5 sunlit: both read as the native engine reads them
    # (before its first tick Basilisk read every start as umbra, the Sun at the Earth's centre).
    for seed, lit in ((3, 0.0), (5, 1.0)):
        native, bsk = _engines([], seed)
        assert native.state.sunlit[0] == lit
        _assert_same_environment(native, bsk)
    native.advance(np.array([1]))
    mission = native.mission
    state = sat_state(native.state, 0, mission.orbit.epoch_utc, native.plant.capacity_J,
                      native.plant.wheel_max_speed)
    bsk.set_state(0, state)
    _assert_same_environment(native, bsk)


def test_wheel_command_acts_one_tick_after_the_software_writes_it(tmp_path):
    # BSK-RL's order: the command the software writes at tick 1 (its first, after the reset's
    # software-free tick 0) is read by the wheels at tick 2, after the spacecraft has moved, and
    # drives [2, 3]. Run before the spacecraft (the old order) it would drive [1, 2].
    sim = reference_sim(tmp_path)
    sim.apply(1)  # charge: a large pointing error, the wheels at their torque limit
    speeds = [sim.read()["wheel_speeds"]]
    for _ in range(3):
        sim.run(1.0)
        speeds.append(sim.read()["wheel_speeds"])
    step = np.abs(np.diff(np.array(speeds), axis=0)).max(axis=1)  # [rad/s] per tick
    assert step[2] > 1.0  # the command's first second
    assert step[0] < 1e-3 * step[2] and step[1] < 1e-3 * step[2]  # nothing before it


def test_thrusters_without_magnetorquers_is_a_config_error():
    from schemas.errors import ConfigError
    from twin.engines import make_engine

    mission = load_mission(LIME, ["twin.engine=basilisk", "magnetorquers=[]", THRUSTERS])
    with pytest.raises(ConfigError, match=r"thrusters: engine 'basilisk' dumps momentum with "
                                          r"magnetorquers only"):
        make_engine(mission, 1, 3600.0)


@pytest.mark.slow
@pytest.mark.parametrize("mission_file", ["lime.yaml", "reference_3u.yaml", "sixu.yaml"])
def test_native_and_basilisk_fly_the_same_orbit(mission_file):
    """The same start, point mass + J2 on both: within the 1 km/day aim scaled to 3 h."""
    from twin.engines.basilisk.sim import BasiliskSim, InitialState
    from twin.engines.native import NativeEngine

    mission = load_mission(ROOT / "missions" / mission_file)
    native = NativeEngine(mission, 1, 86400.0)
    native.reset(np.array([0]), [np.random.default_rng(0)])
    s = native.state
    from datetime import timedelta

    init = InitialState(
        epoch=mission.orbit.epoch_utc + timedelta(seconds=float(s.start_offset_s[0])),
        r_BN_N=s.r_N[0].copy(), v_BN_N=s.v_N[0].copy(), sigma_BN=np.zeros(3),
        omega_BN_B=np.zeros(3), wheel_speeds=s.wheel_speeds[0].copy(),
        battery_charge_J=float(s.charge_J[0]))
    sim = BasiliskSim(mission, init, disturbances=False)
    sim.apply(0)
    interval = sim.run(3 * 3600.0)
    t = s.start_offset_s[0] + interval.t_s
    r, _ = native.plant.orbit.state(np.full_like(t, s.M0_rad[0]), t)
    err = np.linalg.norm(r - interval.r_BN_N, axis=1)
    assert err.max() < 125.0
