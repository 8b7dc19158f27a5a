"""Round trip: twin state -> telemetry columns (mission names, units) -> translator -> the twin's
own observation."""

from __future__ import annotations

import numpy as np
import pytest

from flight_bundle.records import file_records
from flight_bundle.translator import Translator
from pipeline.telemetry_writer import telemetry_record, units_of, write_telemetry

DAY_S = 86400.0


@pytest.fixture(scope="module")
def states(lime):
    """States of a seeded lime rollout with mixed actions (charging and discharging)."""
    from twin import make_env

    env = make_env(lime, seed=11, duration_s=0.25 * DAY_S)
    env.reset(seed=11)
    rng = np.random.default_rng(11)
    out = [env.unwrapped.state]
    for _ in range(40):
        _, _, term, trunc, _ = env.step(int(rng.integers(3)))
        out.append(env.unwrapped.state)
        if term or trunc:
            break
    return out


def rollout(mission, seed: int, steps: int):
    from twin import make_env

    env = make_env(mission, seed=seed, duration_s=0.25 * DAY_S)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out = [env.unwrapped.state]
    for _ in range(steps):
        _, _, term, trunc, _ = env.step(int(rng.integers(len(mission.action_spec.actions))))
        out.append(env.unwrapped.state)
        if term or trunc:
            break
    return out


def test_round_trip_on_a_mission_with_another_naming_scheme():
    """sixu: MRP telemetry, gyro in mrad/s, four wheels, stored energy in W*h, Sun sensor."""
    from schemas.loader import load_mission
    from twin.observation import observation_of

    sixu = load_mission("missions/sixu.yaml")
    tr = Translator(sixu.translator_config, sixu.observation_spec)
    for state in rollout(sixu, 5, 20):
        record = telemetry_record(state, sixu)
        np.testing.assert_allclose(
            tr.translate(record).observation, observation_of(state, sixu), rtol=1e-5, atol=1e-6
        )


def test_round_trip_gives_the_twin_observation(lime, states):
    from twin.observation import observation_of

    tr = Translator(lime.translator_config, lime.observation_spec)
    signs = set()
    for state in states:
        record = telemetry_record(state, lime)
        assert set(record) == set(lime.telemetry.columns)
        want = observation_of(state, lime)  # the twin's own observation builder (float32)
        got = tr.translate(record).observation
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
        signs.add(record["EPS_BATT_DIR"])
    assert signs == {1.0, -1.0}  # both battery directions were exercised


def test_records_are_in_the_mission_units(lime, states):
    record = telemetry_record(states[0], lime)
    s = states[0]
    assert record["RW1_SPEED"] == pytest.approx(s.wheel_speeds[0] * 60 / (2 * np.pi))  # rpm
    assert record["GPS_POS_X"] == pytest.approx(s.r_BN_N[0] / 1000.0)  # km
    assert record["ADCS_RATE_Z"] == pytest.approx(np.degrees(s.omega_BN_B[2]))  # deg/s
    assert record["EPS_BATT_I"] == pytest.approx(abs(s.battery_power_W) / 7.4 * 1000.0)  # mA
    assert units_of(lime)["RW1_SPEED"] == "rpm"


@pytest.mark.parametrize("suffix", [".csv", ".jsonl"])
def test_files_replay_through_the_translator(lime, states, tmp_path, suffix):
    from twin.observation import observation_of

    records = [telemetry_record(s, lime) for s in states[:5]]
    path = write_telemetry(tmp_path / f"t{suffix}", lime, records)
    tr = Translator(lime.translator_config, lime.observation_spec)
    back = list(file_records(path))
    assert len(back) == 5 and all(r["units"]["RW1_SPEED"] == "rpm" for r in back)
    for rec, state in zip(back, states[:5], strict=True):
        np.testing.assert_allclose(
            tr.translate(rec).observation, observation_of(state, lime), rtol=1e-5, atol=1e-6
        )



def test_sun_sensor_columns_read_zero_in_umbra():
    """sixu's css_sun_* columns carry sun_B: the body-frame Sun direction, zero in eclipse."""
    from schemas.loader import load_mission

    sixu = load_mission("missions/sixu.yaml")
    states = rollout(sixu, seed=5, steps=120)
    lit = [s for s in states if not s.eclipse]
    dark = [s for s in states if s.eclipse]
    assert lit and dark
    cols = ["css_sun_x", "css_sun_y", "css_sun_z"]
    for s in dark:
        assert [telemetry_record(s, sixu)[c] for c in cols] == [0.0, 0.0, 0.0]
    for s in lit:
        np.testing.assert_allclose([telemetry_record(s, sixu)[c] for c in cols], s.sun_B)


def test_a_rollout_that_stops_early_says_why_and_the_cli_does_not_say_ok(lime, tmp_path):
    from typer.testing import CliRunner

    from pipeline.cli.app import app
    from pipeline.telemetry_writer import rollout

    day = 86400.0
    for seed in range(4):  # random actions end most days at a failure; find one that does
        records, stopped = rollout(lime, seed, day)
        if stopped:
            break
    else:
        pytest.skip("no seed stopped early")
    assert len(records) < day / lime.episode.decision_interval + 1
    assert "failed at t = " in stopped and "random actions" in stopped
    r = CliRunner().invoke(app, ["telemetry", "missions/lime.yaml", "--out", str(tmp_path / "t.csv"),
                                 "--seed", str(seed), "--days", "1"])
    assert r.exit_code == 0, r.output
    assert "stopped early" in r.output and " ok " not in f" {r.output} " and f"{len(records)} records" in r.output
    full, none = rollout(lime, seed, 600.0)  # two decisions: no failure that soon
    assert none is None and len(full) == 3
