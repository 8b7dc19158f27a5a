"""Ingest of ERMINAZ-2's real packets (a SatNOGS DB CSV export), values worked out by hand.

ERMINAZ-2's frame is a 6-byte CCSDS TM transfer frame header and a 6-byte space packet header,
then the packet's big-endian payload (layout of satnogs-decoders' erminaz2.ksy, after the
mission's XTCE database): APID 300 is the basic telemetry (power first), APID 400 the sensor
board (IEEE floats).
"""

from __future__ import annotations

import struct
from datetime import UTC, datetime

import pytest

from pipeline.beacons.ingest import ingest
from tests.pipeline.beacons.conftest import DATA

PAYLOAD = 6 + 6


def _frames() -> list[bytes]:
    lines = (DATA / "erminaz2_db_export.csv").read_text().splitlines()
    return [bytes.fromhex(line.split("|")[1]) for line in lines]


@pytest.fixture(scope="module")
def erminaz2():
    from schemas.loader import load_mission

    return load_mission(DATA / "erminaz2.yaml")


def test_erminaz2_values_by_hand(satnogs, erminaz2):
    result = ingest(erminaz2, DATA / "erminaz2_db_export.csv")
    basic, sensors, empty = _frames()
    assert (result.frames, result.refused, result.notes) == (3, [], [])
    # the third packet is an APID 400 whose sensor data is the 0xdeadbeaf fill: no field
    assert empty[PAYLOAD + 4:PAYLOAD + 8] == bytes.fromhex("deadbeaf")
    assert [s.index for s in result.skipped] == [3]
    r1, r2 = (r.values for r in result.records)
    # APID 300: current s16 at 0 [mA] (negative: the cell discharges), voltage u16 at 2 [mV],
    # temperature s8 at 7 [degC], SOC s8 at 29 [%]
    assert r1["POWER_I"] == struct.unpack_from(">h", basic, PAYLOAD)[0] == -41
    assert r1["POWER_V"] == struct.unpack_from(">H", basic, PAYLOAD + 2)[0] == 4143
    assert r1["POWER_TEMP"] == struct.unpack_from(">b", basic, PAYLOAD + 7)[0] == 20
    assert r1["POWER_SOC"] == struct.unpack_from(">b", basic, PAYLOAD + 29)[0] == 94
    assert "ROT_REAL" not in r1
    # APID 400: temperature f32 at 22; rotation (real, i, j, k) f32 at 26; magnetic field f32
    # at 46 [uT]; angular velocity f32 at 68 [rad/s]
    assert r2["SB_TEMP"] == struct.unpack_from(">f", sensors, PAYLOAD + 22)[0] == -10.875
    q = struct.unpack_from(">4f", sensors, PAYLOAD + 26)
    assert [r2[c] for c in ("ROT_REAL", "ROT_I", "ROT_J", "ROT_K")] == list(q)
    assert sum(x * x for x in q) == pytest.approx(1.0, abs=1e-3)  # a unit quaternion
    assert [r2[c] for c in ("MAG_X", "MAG_Y", "MAG_Z")] == list(
        struct.unpack_from(">3f", sensors, PAYLOAD + 46)) == [46.0, -36.9375, 12.5625]
    assert [r2[c] for c in ("ANG_VEL_X", "ANG_VEL_Y", "ANG_VEL_Z")] == list(
        struct.unpack_from(">3f", sensors, PAYLOAD + 68))
    assert "POWER_V" not in r2
    # time: the station's reception, s since the clock's epoch (2026-10-11T00:00Z)
    assert result.records[0].station_time == datetime(2026, 10, 11, 21, 54, 37, tzinfo=UTC)
    assert [r["T_RX"] for r in (r1, r2)] == [21 * 3600 + 54 * 60 + 37, 21 * 3600 + 55 * 60 + 42]


def test_time_from_a_decoder_field(satnogs, tmp_path):
    """The spacecraft's own clock instead of the station's: ERMINAZ-2's uptime counter (u32 at
    payload offset 46, after the power and antenna blocks) feeds an uptime clock's column."""
    from schemas.loader import load_mission

    text = (DATA / "erminaz2.yaml").read_text()
    old_clock = 'clock: {system: utc, epoch: "2026-10-11T00:00:00Z", scale: s, source: station}'
    assert old_clock in text
    text = text.replace(old_clock, "clock: {system: uptime, scale: s}")
    text = text.replace("        power_voltage: POWER_V\n", "        power_voltage: POWER_V\n"
                                                            "        uptime: T_RX\n")
    path = tmp_path / "uptime.yaml"
    path.write_text(text)
    result = ingest(load_mission(path), DATA / "erminaz2_db_export.csv")
    basic, sensors = result.records
    assert basic.values["T_RX"] == struct.unpack_from(">I", _frames()[0], PAYLOAD + 46)[0] == 78470
    assert basic.origin["T_RX"] == "uptime"
    assert "T_RX" not in sensors.values  # the sensor board's packet carries no uptime
