"""``pipeline beacons decode``: the three output formats, read back by their readers."""

from __future__ import annotations

import json

import pytest
from typer.testing import CliRunner

from pipeline.cli.app import app
from tests.pipeline.beacons.conftest import DATA

runner = CliRunner()
MISSION = str(DATA / "cpsat.yaml")
EXPORT = str(DATA / "cpsat_db_export.json")


def _decode(out, *extra):
    result = runner.invoke(app, ["beacons", "decode", MISSION, EXPORT, "--out", str(out), *extra])
    assert result.exit_code == 0, result.output
    return result


def test_csv_is_what_flight_bundle_reads(satnogs, tmp_path):
    from flight_bundle.records import file_records

    result = _decode(tmp_path / "b.csv")
    assert "5 records from 10 frames (Cpsat, satnogs-decoders" in result.stdout
    assert "refused 0, skipped 5, duplicates 0" in result.stdout
    assert result.stderr.count("skipped: frame") == 5
    header = (tmp_path / "b.csv").read_text().splitlines()[0]
    assert header == ("satnogs_frame,satnogs_station_time,satnogs_station,T_RX [s],Q_W,Q_X,Q_Y,"
                      "Q_Z,GYRO_X [deg/s],GYRO_Y [deg/s],GYRO_Z [deg/s],RW_X [rpm],RW_Y [rpm],"
                      "RW_Z [rpm],SUN_X,SUN_Y,SUN_Z,ECLIPSE,SOC [%],BATT_V [V],BATT_I [mA],BATT_DIR,"
                      "T_BATT [degC]")
    records = list(file_records(tmp_path / "b.csv"))
    assert len(records) == 5
    first = records[0]  # mode 4 at 11:22:55, the earliest reception: the SOC only
    assert first["satnogs_station_time"] == "2026-10-07T11:22:55Z"
    assert first["T_RX"] == repr(40975.0)  # 11:22:55 after the clock's epoch, in s
    assert first["units"]["T_RX"] == "s" and first["units"]["SOC"] == "%"
    assert float(first["SOC"]) == 89
    # not in this beacon type: an empty cell, which the onboard reader takes for absent
    assert "GYRO_X" not in first and "BATT_V" not in first
    assert (tmp_path / "b.csv").read_text().splitlines()[1] == (
        "10,2026-10-07T11:22:55Z,1664,40975.0" + "," * 15 + "89.0" + "," * 4)


def test_jsonl_omits_absent_columns(satnogs, tmp_path):
    from flight_bundle.records import file_records

    _decode(tmp_path / "b.jsonl")
    lines = [json.loads(line) for line in (tmp_path / "b.jsonl").read_text().splitlines()]
    assert len(lines) == 5
    sun = next(line for line in lines if "SUN_X" in line)
    assert set(sun) == {"satnogs_frame", "satnogs_station_time", "satnogs_station", "T_RX",
                        "SUN_X", "SUN_Y", "SUN_Z", "ECLIPSE", "units"}
    assert sun["units"] == {"T_RX": "s"} and sun["SUN_Z"] == pytest.approx(0.767)
    assert len(list(file_records(tmp_path / "b.jsonl"))) == 5


def test_parquet_is_what_replay_reads(satnogs, tmp_path):
    from pipeline.downlink.replay import telemetry_records

    _decode(tmp_path / "b.parquet", "--format", "parquet")
    records = list(telemetry_records(tmp_path / "b.parquet"))
    assert len(records) == 5
    gyro = next(r for r in records if "GYRO_X" in r)
    assert gyro["units"]["GYRO_X"] == "deg/s"
    assert gyro["GYRO_X"] == pytest.approx(-0.79) and gyro["BATT_V"] == pytest.approx(8.138665)
    assert "SUN_X" not in gyro  # a null is a column the record lacks, as onboard


def test_errors_exit_2_with_one_line(satnogs, tmp_path):
    result = runner.invoke(app, ["beacons", "decode", MISSION, EXPORT, "--out",
                                 str(tmp_path / "b.txt")])
    assert result.exit_code == 2
    assert "cannot tell the format" in result.stderr
    result = runner.invoke(app, ["beacons", "decode", MISSION, str(tmp_path / "none.json"),
                                 "--out", str(tmp_path / "b.csv")])
    assert result.exit_code == 2 and "no such frames file" in result.stderr
    result = runner.invoke(app, ["beacons", "decode", MISSION, EXPORT, "--decoder", "Nope",
                                 "--out", str(tmp_path / "b.csv")])
    assert result.exit_code == 2 and "no SatNOGS decoder 'Nope'" in result.stderr
