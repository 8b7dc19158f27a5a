"""Real beacons through the bundle's translator and ``pipeline replay``.

The ingested records of tests/data/satnogs/ go through the onboard translator with each test
mission's conversions (scalar-first quaternion, SOC in %, a signed current or a magnitude with
a direction state, housekeeping temperatures and magnetometer). The expected observation is
worked out here from the decoded values: the quaternion's attitude matrix, its MRPs (Schaub &
Junkins, eqs. 3.40 and 3.133), the rate over its scale, the SOC as a fraction.

A round of beacon types is one record here when the test merges them: the translator holds a
column's latest value for its ``max_age`` (the rounds below fall within it).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from pipeline.beacons.ingest import ingest
from pipeline.cli.app import app
from schemas.errors import TelemetryError
from tests.pipeline.beacons.conftest import DATA, cpsat_frames

runner = CliRunner()


def _translator(mission):
    from flight_bundle.translator import Translator

    return Translator(mission.translator_config, mission.observation_spec)


def _record(result, records):
    """One record of the given ingested records' columns (the later ones win), with units."""
    merged: dict[str, object] = {}
    for record in records:
        merged.update(record.values)
    merged["units"] = {c: u for c, u in result.units.items() if u and c in merged}
    return merged


def _mrp_by_hand(q0, q1, q2, q3):
    """MRPs of [BN] from a scalar-first Hamilton quaternion that rotates body into reference."""
    n = np.sqrt(q0 * q0 + q1 * q1 + q2 * q2 + q3 * q3)  # the sensor's float32 rounding
    q0, q1, q2, q3 = q0 / n, q1 / n, q2 / n, q3 / n
    # the active rotation of q is [NB]; [BN] is its transpose
    NB = np.array([
        [1 - 2 * (q2 * q2 + q3 * q3), 2 * (q1 * q2 - q0 * q3), 2 * (q1 * q3 + q0 * q2)],
        [2 * (q1 * q2 + q0 * q3), 1 - 2 * (q1 * q1 + q3 * q3), 2 * (q2 * q3 - q0 * q1)],
        [2 * (q1 * q3 - q0 * q2), 2 * (q2 * q3 + q0 * q1), 1 - 2 * (q1 * q1 + q2 * q2)],
    ])
    BN = NB.T
    b0 = 0.5 * np.sqrt(1 + np.trace(BN))  # Euler parameters of [BN] (eq. 3.40, b0 > 0 here)
    b = np.array([BN[1, 2] - BN[2, 1], BN[2, 0] - BN[0, 2], BN[0, 1] - BN[1, 0]]) / (4 * b0)
    sigma = b / (1 + b0)  # eq. 3.133; |sigma| <= 1 as b0 >= 0
    return sigma


@pytest.fixture(scope="module")
def erminaz2():
    from schemas.loader import load_mission

    return load_mission(DATA / "erminaz2.yaml")


def test_erminaz2_round_translates_value_by_value(satnogs, erminaz2):
    result = ingest(erminaz2, DATA / "erminaz2_db_export.csv")
    basic, sensors = result.records
    assert sensors.values["T_RX"] - basic.values["T_RX"] == 65  # within max_age 90 s
    translation = _translator(erminaz2).translate(_record(result, [basic, sensors]))
    obs = dict(zip(erminaz2.observation_spec.names, translation.observation, strict=True))
    q = [sensors.values[c] for c in ("ROT_REAL", "ROT_I", "ROT_J", "ROT_K")]
    sigma = _mrp_by_hand(*q)
    assert [obs[f"sigma_BN[{i}]"] for i in range(3)] == pytest.approx(sigma, abs=1e-9)
    scale = np.deg2rad(5.0)  # omega_BN_B's scale, 5 deg/s
    omega = [sensors.values[c] for c in ("ANG_VEL_X", "ANG_VEL_Y", "ANG_VEL_Z")]  # rad/s
    assert [obs[f"omega_BN_B[{i}]"] for i in range(3)] == pytest.approx(np.array(omega) / scale)
    assert obs["battery_charge_fraction"] == pytest.approx(basic.values["POWER_SOC"] / 100) == 0.94
    signals = translation.signals
    # the fuel gauge's -41 mA, charging_positive: the cell discharges at 0.041 A
    assert signals["battery_current"][0] == pytest.approx(-41e-3)
    assert signals["battery_voltage"][0] == pytest.approx(4143e-3)
    # time: the station's reception, s since the clock's epoch = the mission epoch
    assert translation.time_s == 21 * 3600 + 55 * 60 + 42
    # housekeeping rides along in its units, never into the observation
    assert translation.telemetry["SB_TEMP"] == -10.875
    assert translation.telemetry["POWER_TEMP"] == 20
    assert [translation.telemetry[c] for c in ("MAG_X", "MAG_Y", "MAG_Z")] == [46.0, -36.9375, 12.5625]


def test_erminaz2_stream_names_what_is_missing(satnogs, erminaz2):
    result = ingest(erminaz2, DATA / "erminaz2_db_export.csv")
    translator = _translator(erminaz2)
    basic, sensors = (_record(result, [r]) for r in result.records)
    with pytest.raises(TelemetryError) as first:  # power only: no attitude or rate yet
        translator.translate(basic)
    for column in ("ROT_REAL", "ROT_I", "ROT_J", "ROT_K", "ANG_VEL_X", "ANG_VEL_Y", "ANG_VEL_Z"):
        assert f"(column {column!r}) is missing" in str(first.value)
    assert "POWER" not in str(first.value)


def test_erminaz2_stream_combines_packets_within_max_age(satnogs, erminaz2):
    result = ingest(erminaz2, DATA / "erminaz2_db_export.csv")
    translator = _translator(erminaz2)
    basic, sensors = (_record(result, [r]) for r in result.records)
    with pytest.raises(TelemetryError):
        translator.translate(basic)
    translation = translator.translate(sensors)  # the SOC of 65 s ago is within max_age
    merged = _translator(erminaz2).translate(_record(result, result.records))
    assert translation.signals["battery_soc"][0] == pytest.approx(0.94)
    assert translation.observation == pytest.approx(merged.observation, abs=1e-12)
    assert translation.time_s == merged.time_s


def test_cpsat_stream_is_refused_naming_what_is_missing_then_the_zero_quaternion(
        satnogs, cpsat_mission):
    result = ingest(cpsat_mission, DATA / "cpsat_db_export.json")
    translator = _translator(cpsat_mission)
    refusals = []
    for record in result.records:  # reception order: modes 4, 1, 2, 5, 7
        with pytest.raises(TelemetryError) as info:
            translator.translate(_record(result, [record]))
        refusals.append(str(info.value))
    # before mode 2 nothing carried the attitude; until mode 7, nothing the Sun vector
    assert all("(column 'Q_W') is missing: no value received yet" in r for r in refusals[:2])
    assert all("(column 'SUN_X') is missing: no value received yet" in r for r in refusals[2:4])
    # mode 7 completes the round (every other value held within max_age 600 s): what is left
    # is the ADCS's all-zero quaternion of mode 2, 300 s earlier
    assert refusals[4] == ("telemetry: quaternion (columns ['Q_W', 'Q_X', 'Q_Y', 'Q_Z']): refused, "
                           "it is all zero (the attitude estimator is off?)")
    merged = _record(result, result.records)
    assert [merged[c] for c in ("Q_W", "Q_X", "Q_Y", "Q_Z")] == [0, 0, 0, 0]


def test_cpsat_round_converts_the_rest(satnogs, cpsat_mission):
    # the same round with the attitude an estimator would give: the other columns convert
    result = ingest(cpsat_mission, DATA / "cpsat_db_export.json")
    record = _record(result, result.records)
    record.update({"Q_W": 1.0, "Q_X": 0.0, "Q_Y": 0.0, "Q_Z": 0.0})
    translation = _translator(cpsat_mission).translate(record)
    obs = dict(zip(cpsat_mission.observation_spec.names, translation.observation, strict=True))
    by_mode = {r.origin.get("BATT_DIR") or r.origin.get("SUN_X") or r.origin.get("GYRO_X"): r
               for r in result.records}
    m2 = by_mode["m02_gyro_w_x"].values
    m5 = by_mode["m05_battery_current_direction"].values
    m7 = by_mode["m07_beacon_sat_u_sun_0"].values
    gyro = np.deg2rad([m2["GYRO_X"], m2["GYRO_Y"], m2["GYRO_Z"]])  # deg/s -> rad/s
    assert [obs[f"omega_BN_B[{i}]"] for i in range(3)] == pytest.approx(gyro / np.deg2rad(5.0))
    assert [obs[f"sun_B[{i}]"] for i in range(3)] == pytest.approx([m7["SUN_X"], m7["SUN_Y"], m7["SUN_Z"]])
    assert obs["battery_charge_fraction"] == pytest.approx(0.89)  # SOC 89 %
    assert [obs[f"wheel_speed_fraction[{i}]"] for i in range(3)] == [0, 0, 0]
    # the current: mode 5's magnitude (the latest) and its direction bit 0 = charging (+1)
    assert translation.signals["battery_current"][0] == pytest.approx(m5["BATT_I"] * 1e-3)
    assert translation.signals["battery_current_direction"][0] == 1.0
    assert translation.signals["battery_voltage"][0] == pytest.approx(m5["BATT_V"])
    assert translation.telemetry["T_BATT"] == pytest.approx(m5["T_BATT"])
    assert translation.time_s == max(r.values["T_RX"] for r in result.records)


@pytest.mark.slow
def test_erminaz2_ingest_then_pipeline_replay_and_serve(satnogs, erminaz2, tmp_path):
    """Frames -> ``pipeline beacons decode`` -> Parquet -> ``pipeline replay`` on a bundle, and
    -> JSON lines and CSV -> the onboard serve loop."""
    from tests.flight_bundle.conftest import build_bundle

    built = build_bundle(tmp_path, erminaz2)
    parquet = tmp_path / "beacons.parquet"
    result = runner.invoke(app, ["beacons", "decode", str(DATA / "erminaz2.yaml"),
                                 str(DATA / "erminaz2_db_export.csv"), "--out", str(parquet)])
    assert result.exit_code == 0, result.output
    out = tmp_path / "replay"
    result = runner.invoke(app, ["replay", str(built.directory), str(parquet), "--out", str(out),
                                 "--format", "jsonl"])
    assert result.exit_code == 0, result.output
    decisions = [json.loads(line) for line in (out / "decisions.jsonl").read_text().splitlines()]
    assert len(decisions) == 2  # one cycle per ingested record
    first, second = decisions
    assert first["time_s"] == 21 * 3600 + 54 * 60 + 37 and second["time_s"] == 21 * 3600 + 55 * 60 + 42
    # no recommendation, naming every missing signal by column
    assert first["action"] is None and len(first["problems"]) == 1
    for column in ("ROT_REAL", "ROT_I", "ROT_J", "ROT_K", "ANG_VEL_X", "ANG_VEL_Y", "ANG_VEL_Z"):
        assert f"(column {column!r}) is missing" in first["problems"][0]
    # the decision records carry what each beacon brought, in the mission's units
    assert first["telemetry"] == {"T_RX": 78877.0, "POWER_V": 4143.0, "POWER_I": -41.0,
                                  "POWER_SOC": 94.0, "POWER_TEMP": 20.0}
    assert second["telemetry"]["SB_TEMP"] == -10.875 and second["telemetry"]["MAG_Y"] == -36.9375
    assert second["telemetry"]["ROT_REAL"] == 0.6357421875
    # the sensor packet, with the power packet's values held (65 s, max_age 90 s): a
    # recommendation from the observation the round gives
    assert second["problems"] == [] and second["action"] in erminaz2.action_spec.names
    assert second["observation"]["battery_charge_fraction"] == pytest.approx(0.94)
    assert sum(second["probs"].values()) == pytest.approx(1.0)
    # the JSON lines output is what the onboard serve loop reads from a file
    from flight_bundle.serve import serve
    from flight_bundle.sink import JsonLinesSink

    for suffix in ("jsonl", "csv"):  # both files the serve loop reads
        lines = tmp_path / f"beacons.{suffix}"
        result = runner.invoke(app, ["beacons", "decode", str(DATA / "erminaz2.yaml"),
                                     str(DATA / "erminaz2_db_export.csv"), "--out", str(lines)])
        assert result.exit_code == 0, result.output
        served = tmp_path / f"served-{suffix}"
        runtime = serve(built.directory, str(lines), served, install_signals=False,
                        sink=JsonLinesSink(served))
        assert runtime.stats.cycles == 2 and runtime.stats.internal_errors == 0
        onboard = [json.loads(line) for line in (served / "decisions.jsonl").read_text().splitlines()]
        for key in ("problems", "telemetry", "action", "probs"):
            assert [d[key] for d in onboard] == [d[key] for d in decisions], (suffix, key)


@pytest.mark.slow
def test_cpsat_ingest_then_pipeline_replay(satnogs, cpsat_mission, tmp_path):
    """CPSat's DB export -> ``pipeline beacons decode`` -> ``pipeline replay``: one cycle per
    record, no recommendation (the ADCS is off), the decoded values in the decision records."""
    from tests.flight_bundle.conftest import build_bundle
    from tests.pipeline.beacons.test_ingest import _s16, _u16

    built = build_bundle(tmp_path, cpsat_mission)
    csv = tmp_path / "beacons.csv"
    result = runner.invoke(app, ["beacons", "decode", str(DATA / "cpsat.yaml"),
                                 str(DATA / "cpsat_db_export.json"), "--out", str(csv)])
    assert result.exit_code == 0, result.output
    out = tmp_path / "replay"
    result = runner.invoke(app, ["replay", str(built.directory), str(csv), "--out", str(out),
                                 "--format", "jsonl"])
    assert result.exit_code == 0, result.output
    decisions = [json.loads(line) for line in (out / "decisions.jsonl").read_text().splitlines()]
    assert [d["time_s"] for d in decisions] == [40975.0, 41115.0, 41135.0, 41395.0, 41435.0]
    assert all(d["action"] is None for d in decisions)
    assert "it is all zero" in decisions[-1]["problems"][0]
    modes = cpsat_frames()
    mode2, mode5 = decisions[2]["telemetry"], decisions[3]["telemetry"]
    assert mode2["BATT_V"] == pytest.approx(_u16(modes[2], 23) * 0.008993)
    assert mode2["GYRO_Y"] == pytest.approx(_s16(modes[2], 43) * 0.01)
    assert mode2["SOC"] == 89 and mode2["Q_W"] == 0
    assert mode5["BATT_I"] == pytest.approx(_u16(modes[5], 17) * 14.662757)
    assert mode5["BATT_DIR"] == 0 and mode5["T_BATT"] == pytest.approx(
        0.372434 * _u16(modes[5], 21) - 273.15)
