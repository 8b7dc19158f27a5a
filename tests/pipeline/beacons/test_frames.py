"""Reading frames: hex lines, the SatNOGS DB JSON and CSV exports, and what is refused."""

from __future__ import annotations

import json
from datetime import UTC, datetime

import pytest

from pipeline.beacons.frames import parse_hex, parse_time, read_frames
from schemas.errors import TelemetryError
from tests.pipeline.beacons.conftest import DATA


def test_hex_lines_skip_comments_and_refuse_bad_lines(tmp_path):
    path = tmp_path / "f.hex"
    path.write_text("# a comment\n\n0a0B ff  # trailing\n0x0102\nzz11\n123\n")
    frames, refused = read_frames(path)
    assert [(f.index, f.data) for f in frames] == [(3, b"\x0a\x0b\xff"), (4, b"\x01\x02")]
    assert [r.index for r in refused] == [5, 6]
    assert "not hex (character 'z')" in refused[0].reason
    assert "odd number of hex digits (3)" in refused[1].reason


def test_parse_hex_limits():
    with pytest.raises(ValueError, match="empty"):
        parse_hex("  ")
    with pytest.raises(ValueError, match="more than"):
        parse_hex("00" * 9000)


def test_parse_time_is_utc():
    assert parse_time("2026-10-07T11:25:15Z") == datetime(2026, 10, 7, 11, 25, 15, tzinfo=UTC)
    assert parse_time("2026-10-07 11:25:15") == datetime(2026, 10, 7, 11, 25, 15, tzinfo=UTC)
    assert parse_time("2026-10-07T13:25:15+02:00") == datetime(2026, 10, 7, 11, 25, 15, tzinfo=UTC)
    with pytest.raises(ValueError, match="not ISO 8601"):
        parse_time("yesterday")


def test_db_json_export_fixture():
    frames, refused = read_frames(DATA / "cpsat_db_export.json")
    assert refused == []
    assert len(frames) == 10
    newest = frames[0]  # the DB lists newest first
    assert newest.station_time == datetime(2026, 10, 7, 13, 0, 57, tzinfo=UTC)
    assert newest.norad_id == 98194 and newest.station == "1664"
    assert {f.station for f in frames} == {"1663", "1664"}
    hexed = {f.data for f in read_frames(DATA / "cpsat_frames.hex")[0]}
    assert {f.data for f in frames} == hexed


def test_db_json_page_and_bad_elements(tmp_path):
    path = tmp_path / "page.json"
    path.write_text(json.dumps({"next": None, "results": [
        {"frame": "0102", "timestamp": "2026-10-07T11:25:15Z", "observer": "N0CALL-AB12cd"},
        "0102",
        {"timestamp": "2026-10-07T11:25:15Z"},
        {"frame": 12, "timestamp": "2026-10-07T11:25:15Z"},
        {"frame": "01", "timestamp": "noon"},
    ]}))
    frames, refused = read_frames(path)
    assert [(f.index, f.station) for f in frames] == [(1, "N0CALL-AB12cd")]
    assert [r.index for r in refused] == [2, 3, 4, 5]
    assert "expected an object" in refused[0].reason
    assert "no 'frame' key" in refused[1].reason
    assert "not hex text" in refused[2].reason
    assert "not ISO 8601" in refused[3].reason


def test_json_that_is_not_a_frame_list_is_an_error(tmp_path):
    path = tmp_path / "x.json"
    path.write_text("{\"count\": 3}")
    with pytest.raises(TelemetryError, match="expected a list of frames"):
        read_frames(path)
    path.write_text("[1,")
    with pytest.raises(TelemetryError, match="not JSON"):
        read_frames(path)
    with pytest.raises(TelemetryError, match="no such frames file"):
        read_frames(tmp_path / "none.hex")


def test_db_csv_export_fixture_and_header_form(tmp_path):
    frames, refused = read_frames(DATA / "erminaz2_db_export.csv")
    assert refused == []
    assert [f.station_time for f in frames] == [
        datetime(2026, 10, 11, 21, 54, 37, tzinfo=UTC),
        datetime(2026, 10, 11, 21, 55, 42, tzinfo=UTC),
        datetime(2026, 10, 11, 21, 56, 55, tzinfo=UTC),
    ]
    assert frames[0].data[:4] == bytes.fromhex("06633630")
    path = tmp_path / "h.csv"
    path.write_text("frame,timestamp\n0102,2026-10-07 11:25:15\nxyz,2026-10-07 11:25:16\n"
                    "0304\n")
    frames, refused = read_frames(path)
    assert [(f.index, f.data) for f in frames] == [(2, b"\x01\x02")]
    assert [r.index for r in refused] == [3, 4]
    assert "got 1 cell(s)" in refused[1].reason
