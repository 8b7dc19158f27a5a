"""Ingest of CPSat's real beacons: decoded, mapped to the test mission's columns, refusals listed.

Expected values are worked out here from the frames' bytes: CPSat's BCN beacon is a 16-byte
AX.25 header, a 17-byte CCSDS header whose last byte is the beacon mode, then the mode's
little-endian payload (layout of satnogs-decoders' cpsat.ksy), each raw count times the scale
the decoder documents.
"""

from __future__ import annotations

import json
import struct
from datetime import UTC, datetime

import pytest

from pipeline.beacons.ingest import ingest
from schemas.errors import ConfigError
from schemas.loader import load_mission
from tests.pipeline.beacons.conftest import DATA, cpsat_frames

PAYLOAD = 16 + 17  # AX.25 header, CCSDS header + beacon mode


def _u16(frame: bytes, at: int) -> int:
    return struct.unpack_from("<H", frame, PAYLOAD + at)[0]


def _s16(frame: bytes, at: int) -> int:
    return struct.unpack_from("<h", frame, PAYLOAD + at)[0]


def _by_frame(result):
    return {r.frame: r for r in result.records}


def test_cpsat_export_values_by_hand(satnogs, cpsat_mission):
    result = ingest(cpsat_mission, DATA / "cpsat_db_export.json")
    assert (result.decoder, result.frames, result.refused, result.duplicates) == ("Cpsat", 10, [], [])
    modes = cpsat_frames()
    export = json.loads((DATA / "cpsat_db_export.json").read_text())
    mode_of = {i: bytes.fromhex(e["frame"])[32] for i, e in enumerate(export, start=1)}
    records = {mode_of[r.frame]: r for r in result.records}
    # modes 1, 2, 5 carry the battery voltage, 2 the attitude, 2 and 4 the SOC, 7 the Sun
    assert sorted(records) == [1, 2, 4, 5, 7]
    assert sorted(mode_of[s.index] for s in result.skipped) == [3, 6, 8, 9, 10]
    m2, m5, m7 = modes[2], modes[5], modes[7]
    # mode 2: battery voltage u16 at 23 x 0.008993 V; gyro s16 at 41, 43, 45 x 0.01 deg/s
    r2 = records[2].values
    assert r2["BATT_V"] == pytest.approx(_u16(m2, 23) * 0.008993) == pytest.approx(8.138665)
    gyro = [r2["GYRO_X"], r2["GYRO_Y"], r2["GYRO_Z"]]
    assert gyro == pytest.approx([_s16(m2, 41 + 2 * i) * 0.01 for i in range(3)])
    assert gyro == pytest.approx([-0.79, 0.44, 0.73])
    # wheel speeds: signed counts at 35, 37, 39 (zero: the wheels are off)
    assert [r2["RW_X"], r2["RW_Y"], r2["RW_Z"]] == [_s16(m2, 35 + 2 * i) for i in range(3)]
    assert records[2].origin["BATT_V"] == "m02_v_battery_voltage"
    # mode 2: SOC u8 at 134 [%]; the ADCS quaternion, four u32 at 87 (all zero: estimator off)
    assert r2["SOC"] == m2[PAYLOAD + 134] == 89
    assert [r2[c] for c in ("Q_W", "Q_X", "Q_Y", "Q_Z")] == list(
        struct.unpack_from("<4I", m2, PAYLOAD + 87)) == [0, 0, 0, 0]
    # current magnitude u16 at 25 x 14.662757 mA (no direction in this mode)
    assert r2["BATT_I"] == pytest.approx(_u16(m2, 25) * 14.662757)
    assert "BATT_DIR" not in r2
    assert records[4].values["SOC"] == 89 and records[4].origin["SOC"] == "m04_soc_pct"
    # mode 5: battery voltage u16 at 15 x 0.008993 V, under another decoder name; current
    # magnitude u16 at 17 x 14.662757 mA; direction u16 at 19, 0 below a raw 512 (charging)
    r5 = records[5].values
    assert r5["BATT_V"] == pytest.approx(_u16(m5, 15) * 0.008993)
    assert records[5].origin["BATT_V"] == "m05_battery_output_voltage"
    assert r5["BATT_I"] == pytest.approx(_u16(m5, 17) * 14.662757) == pytest.approx(395.894439)
    assert _u16(m5, 19) < 512 and r5["BATT_DIR"] == 0
    # the battery board's temperature: u16 at 21, 0.372434 x raw - 273.15 degC
    assert r5["T_BATT"] == pytest.approx(0.372434 * _u16(m5, 21) - 273.15)
    # mode 7: the Sun unit vector, s16 at 175, 177, 179 / 1000
    r7 = records[7].values
    sun = [_s16(m7, 175 + 2 * i) / 1000 for i in range(3)]
    assert [r7["SUN_X"], r7["SUN_Y"], r7["SUN_Z"]] == pytest.approx(sun)
    assert sum(s * s for s in sun) == pytest.approx(1.0, abs=0.01)
    # eclipse s8 at 187: -1, the ADCS does not know
    assert r7["ECLIPSE"] == struct.unpack_from("<b", m7, PAYLOAD + 187)[0] == -1
    # a partial record: nothing filled in
    assert set(r7) == {"SUN_X", "SUN_Y", "SUN_Z", "ECLIPSE", "T_RX"}
    # time: the station's reception, in seconds since the mission epoch (2026-10-07T00:00Z)
    t_rx = datetime(2026, 10, 7, 11, 25, 35, tzinfo=UTC)  # mode 2's SatNOGS timestamp
    assert records[2].station_time == t_rx
    assert records[2].values["T_RX"] == 11 * 3600 + 25 * 60 + 35
    assert records[2].station == "1664" and records[7].station == "1664"
    # reception order, whatever order the export lists them in
    times = [r.values["T_RX"] for r in result.records]
    assert times == sorted(times)
    coverage = result.coverage()
    assert (coverage["T_RX"], coverage["BATT_V"], coverage["SOC"], coverage["SUN_X"]) == (5, 3, 2, 1)


def test_bad_frames_are_counted_and_listed_never_fatal(satnogs, cpsat_mission, tmp_path):
    modes = cpsat_frames()
    good = modes[2]
    altered = bytearray(good)
    altered[32] = 11  # beacon mode 11 does not exist
    lines = [good.hex(), good[:100].hex(), "nothex", (good + b"\x00").hex(),
             bytes(altered).hex(), modes[7].hex(), good.hex()]
    path = tmp_path / "frames.hex"
    path.write_text("\n".join(lines) + "\n")
    result = ingest(cpsat_mission, path)
    assert [r.frame for r in result.records] == [1, 6]
    assert [r.index for r in result.refused] == [2, 3, 4, 5]
    reasons = [r.reason for r in result.refused]
    assert reasons[0].startswith("frame 2: Cpsat cannot decode it (")
    assert "line 3: not hex" in reasons[1]
    assert all("cannot decode it" in r for r in reasons[2:])
    assert result.duplicates == [(7, 1)]  # the same bytes again: kept once
    # no station timestamps in a hex file: the station-time column is left out, and said
    assert [n.index for n in result.notes] == [1, 6]
    assert "no station timestamp" in result.notes[0].reason
    assert all("T_RX" not in r.values for r in result.records)


def test_other_satellite_in_an_export_is_refused(satnogs, cpsat_mission, tmp_path):
    export = json.loads((DATA / "cpsat_db_export.json").read_text())
    export[0]["norad_cat_id"] = 12345
    path = tmp_path / "e.json"
    path.write_text(json.dumps(export))
    result = ingest(cpsat_mission, path)
    assert [r.index for r in result.refused] == [1]
    assert "filed under NORAD 12345, the mission's satellite is 98194" in result.refused[0].reason


def _mission(tmp_path, old: str, new: str):
    text = (DATA / "cpsat.yaml").read_text()
    assert old in text
    path = tmp_path / "m.yaml"
    path.write_text(text.replace(old, new))
    return path


def test_fields_of_one_column_that_disagree_leave_it_out(satnogs, tmp_path):
    # two fields of mode 2 mapped to one column: the voltage and the 5 V rail disagree
    path = _mission(tmp_path, "        m02_v_battery_voltage: BATT_V\n",
                    "        m02_v_battery_voltage: BATT_V\n        m02_v_bat_5_v_voltage: BATT_V\n")
    result = ingest(load_mission(path), DATA / "cpsat_db_export.json")
    mode2 = [n for n in result.notes if "disagree" in n.reason]
    assert len(mode2) == 1
    assert "column 'BATT_V' disagree (m02_v_battery_voltage=8.13866, m02_v_bat_5_v_voltage=5.0439)" \
        in mode2[0].reason
    record = next(r for r in result.records if r.frame == mode2[0].index)
    assert "BATT_V" not in record.values and "GYRO_X" in record.values


def test_text_or_non_finite_field_is_left_out_and_said(cpsat_mission):
    from pipeline.beacons.frames import Frame
    from pipeline.beacons.ingest import _Mapper

    mapper = _Mapper(cpsat_mission.telemetry.sources.satnogs, cpsat_mission)
    record, notes = mapper.record(Frame(4, b""), {"m02_gyro_w_x": "ON", "m02_gyro_w_y": float("nan"),
                                                  "m02_gyro_w_z": 0.5})
    assert record.values == {"GYRO_Z": 0.5}
    assert [n.reason for n in notes] == [
        "frame 4: field 'm02_gyro_w_x' is 'ON', not a finite number; column 'GYRO_X' left out",
        "frame 4: field 'm02_gyro_w_y' is nan, not a finite number; column 'GYRO_Y' left out",
        "frame 4: no station timestamp in the input; column 'T_RX' left out",
    ]
    assert mapper.record(Frame(5, b""), {"beacon_mode": 3}) == (None, [])


def test_flag_field_is_a_number(satnogs, tmp_path):
    # CPSat's mode 6 status flags decode as booleans: False is 0, not dropped
    path = _mission(tmp_path, "        m02_gyro_w_x: GYRO_X ",
                    "        m06_transmitter_status_idle: GYRO_X\n        m02_gyro_w_x: GYRO_X ")
    result = ingest(load_mission(path), DATA / "cpsat_db_export.json")
    flag = [r for r in result.records if r.origin.get("GYRO_X") == "m06_transmitter_status_idle"]
    assert len(flag) == 1 and flag[0].values["GYRO_X"] == 0.0  # a False flag is 0, not dropped


def test_unknown_decoder_and_fields_are_config_errors(satnogs, cpsat_mission, tmp_path):
    with pytest.raises(ConfigError, match=r"no SatNOGS decoder 'Cpsatt'; did you mean 'Cpsat'"):
        ingest(cpsat_mission, DATA / "cpsat_frames.hex", decoder="Cpsatt")
    with pytest.raises(ConfigError, match=r"the mission's decoder is 'Cpsat', --decoder says "
                                          r"'Erminaz2'"):
        ingest(cpsat_mission, DATA / "cpsat_frames.hex", decoder="Erminaz2")
    assert ingest(cpsat_mission, DATA / "cpsat_frames.hex", decoder="cpsat").decoder == "Cpsat"
    path = _mission(tmp_path, "m02_gyro_w_x: GYRO_X", "m02_gyro_wx: GYRO_X")
    with pytest.raises(ConfigError) as info:
        ingest(load_mission(path), DATA / "cpsat_frames.hex")
    (problem,) = info.value.problems
    assert problem.field == "telemetry.sources.satnogs.fields.m02_gyro_wx"
    assert "reports no field 'm02_gyro_wx'; did you mean 'm02_gyro_w_x'?" in problem.message


def test_missing_extra_names_it(satnogs, cpsat_mission, monkeypatch):
    import builtins

    real = builtins.__import__

    def no_satnogs(name, *args, **kwargs):
        if name.startswith("satnogsdecoders"):
            raise ImportError("No module named 'satnogsdecoders'")
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_satnogs)
    with pytest.raises(ConfigError, match=r"optional extra 'satnogs' \(AGPL-3.0\): pip install "
                                          r"'\.\[satnogs\]'"):
        ingest(cpsat_mission, DATA / "cpsat_frames.hex")


def test_mission_without_source_says_so(satnogs):
    from schemas.loader import load_mission

    lime = load_mission("missions/lime.yaml")
    with pytest.raises(ConfigError, match="telemetry.sources.satnogs: the mission has no SatNOGS"):
        ingest(lime, DATA / "cpsat_frames.hex")


@pytest.mark.parametrize(("old", "new", "field", "message"), [
    ("m02_gyro_w_y: GYRO_Y", "m02_gyro_w_y: GYRO_YY", "telemetry.sources.satnogs.fields.m02_gyro_w_y",
     "no telemetry column 'GYRO_YY'; did you mean 'GYRO_Y'?"),
    ("        m02_gyro_w_x: GYRO_X ", "        spacecraft_seconds_raw: T_RX\n        m02_gyro_w_x: GYRO_X ",
     "telemetry.sources.satnogs.fields.spacecraft_seconds_raw",
     "column 'T_RX' is the time column, which telemetry.clock takes from the receiving station"),
    ("decoder: Cpsat", "decoder: Cp-sat", "telemetry.sources.satnogs.decoder",
     "expected a decoder class name like 'Cpsat', got 'Cp-sat'"),
])
def test_source_section_checked_at_pipeline_check(tmp_path, old, new, field, message):
    path = _mission(tmp_path, old, new)
    with pytest.raises(ConfigError) as info:
        load_mission(path)
    found = [p for p in info.value.problems if p.field == field]
    assert found and message in found[0].message, info.value.problems
