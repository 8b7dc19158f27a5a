"""The telemetry section's conversions: checked at ``pipeline check``, resolved at bundle time."""

from __future__ import annotations

import copy
from datetime import UTC, datetime

import numpy as np
import pytest

from schemas.conversions import Clock, Rotation, TelemetryColumn
from schemas.frames import teme_to_j2000
from schemas.leap_seconds import tai_minus_utc
from schemas.quantity import parse_quantity, unit_affine
from schemas.telemetry_resolution import clock_offset_s
from tests.conftest import MISSIONS


@pytest.fixture(scope="module")
def twou_data():
    from schemas.loader import compose

    return compose(MISSIONS / "twou.yaml")


def mission_with(data, edit):
    from schemas.mission import MissionConfig

    data = copy.deepcopy(data)
    edit(data)
    return MissionConfig.model_validate(data)


def problems_of(data, edit) -> str:
    with pytest.raises(Exception) as info:
        mission_with(data, edit)
    return str(info.value)


def test_temperatures_are_affine_through_unyt():
    assert unit_affine("degC", "temperature") == (1.0, 273.15)
    assert parse_quantity("32 degF", "temperature") == pytest.approx(273.15, abs=1e-9)
    assert parse_quantity("-40 degC", "temperature") == pytest.approx(233.15)
    col = TelemetryColumn(quantity="temperature", unit="degC", decode="uint16", scale=0.372434,
                          offset=-273.15, feeds="housekeeping")
    assert col.raw_affine == (0.372434, -273.15)


@pytest.mark.parametrize(("column", "message"), [
    ({"quantity": "angular_velocity", "unit": "rpm", "decode": "int17x", "feeds": "wheel_speed[0]"},
     "unknown integer decoding 'int17x'"),
    ({"quantity": "angular_velocity", "unit": "rpm", "decode": "int64", "feeds": "wheel_speed[0]"},
     "unknown integer decoding 'int64'"),
    ({"quantity": "dimensionless", "feeds": "eclipse", "states": {0: "sunlit"}, "scale": 2.0},
     "a scale, offset or integer decoding applies to a numeric measurement"),
    ({"quantity": "dimensionless", "feeds": "sun_B[0]", "states": {0: "sunlit"}},
     "states or threshold map raw codes to states"),
    ({"quantity": "dimensionless", "feeds": "eclipse", "states": {0: "dark"}},
     "unknown state 'dark' for eclipse"),
    ({"quantity": "dimensionless", "feeds": "validity", "states": {0: "invalid", 1: "valid"}},
     "a validity flag needs voids"),
    ({"quantity": "voltage", "unit": "V", "feeds": "battery_voltage", "sign": "charging_positive"},
     "sign belongs to a battery_current column"),
    ({"quantity": "temperature", "unit": "degC", "feeds": "housekeeping", "simulated": "20 V"},
     'simulated: expected a temperature like "20 degC", got "20 V"'),
    ({"quantity": "temperature", "unit": "mV", "feeds": "housekeeping"},
     "unit 'mV' is incompatible with quantity 'temperature'"),
])
def test_a_bad_column_is_refused_with_the_reason(column, message):
    with pytest.raises(Exception, match=message.replace("(", r"\(").replace(")", r"\)")):
        TelemetryColumn.model_validate(column)


def test_mission_checks_name_the_field(twou_data):
    def no_convention(d):
        del d["telemetry"]["attitude"]

    assert "declare its convention" in problems_of(twou_data, no_convention)

    def two_directions(d):
        d["telemetry"]["columns"]["dir"] = {"quantity": "dimensionless",
                                            "feeds": "battery_current_direction"}

    assert "both give the direction" in problems_of(twou_data, two_directions)

    def clock_unit(d):
        d["telemetry"]["columns"]["obc_gps_time"]["unit"] = "ms"

    assert "the clock counts in s, the column says 'ms'" in problems_of(twou_data, clock_unit)

    def stale_time(d):
        d["telemetry"]["columns"]["obc_gps_time"]["max_age"] = "60 s"

    assert "cannot be stale" in problems_of(twou_data, stale_time)

    def bad_void(d):
        d["telemetry"]["columns"]["flag"] = {"quantity": "dimensionless", "feeds": "validity",
                                             "voids": ["sun_C"]}

    assert "voids: unknown signal 'sun_C'" in problems_of(twou_data, bad_void)

    def vector_with_scalar(d):
        d["telemetry"]["attitude"]["quaternion"]["order"] = "vector_only"

    assert "a vector_only quaternion has components quaternion[0..2]" in problems_of(
        twou_data, vector_with_scalar)

    def wheels(d):
        d["telemetry"]["mounting"] = {"wheels": [[1, 0], [0, 1]]}

    assert "expected a 3 x 3 matrix" in problems_of(twou_data, wheels)


def test_a_mounting_must_be_a_rotation():
    assert np.array_equal(Rotation(axes=("+y", "-x", "+z")).matrix,
                          [[0, -1, 0], [1, 0, 0], [0, 0, 1]])
    with pytest.raises(Exception, match="not a rotation"):
        Rotation(axes=("+x", "+x", "+z"))
    with pytest.raises(Exception, match="not a rotation"):
        Rotation(dcm=((1, 0, 0), (0, 1, 0), (0, 0, -1)))  # a reflection


def test_the_battery_capacity_in_amp_hours(twou_data):
    m = mission_with(twou_data, lambda d: None)
    assert m.battery.capacity == pytest.approx(2.6 * 3600 * 7.2)


def test_leap_seconds_and_clock_offsets():
    assert tai_minus_utc(datetime(2016, 12, 31, tzinfo=UTC)) == 36
    assert tai_minus_utc(datetime(2017, 1, 1, tzinfo=UTC)) == 37
    epoch = datetime(2025, 6, 1, tzinfo=UTC)
    # GPS: seconds since 1980-01-06 that run 18 s ahead of UTC in 2025
    gps = clock_offset_s(Clock(system="gps"), epoch)
    assert -gps == pytest.approx((epoch - datetime(1980, 1, 6, tzinfo=UTC)).total_seconds() + 18)
    tai = clock_offset_s(Clock(system="tai", epoch=datetime(2000, 1, 1, tzinfo=UTC)), epoch)
    assert -tai == pytest.approx((epoch - datetime(2000, 1, 1, tzinfo=UTC)).total_seconds() + 37)
    unix = clock_offset_s(Clock(system="utc", epoch=datetime(1970, 1, 1, tzinfo=UTC)), epoch)
    assert -unix == (epoch - datetime(1970, 1, 1, tzinfo=UTC)).total_seconds()
    assert clock_offset_s(Clock(system="uptime"), epoch) == 0.0
    with pytest.raises(Exception, match="needs its epoch"):
        Clock(system="tai")


def test_a_clock_past_the_leap_second_table_is_refused():
    """TAI and GPS clocks need TAI - UTC at the epoch: past the table, refuse; UTC clocks do not."""
    from schemas.errors import UnitError
    from schemas.leap_seconds import VALID_UNTIL

    assert tai_minus_utc(VALID_UNTIL) == 37
    late = VALID_UNTIL.replace(year=VALID_UNTIL.year + 1)
    with pytest.raises(UnitError, match="leap-second table holds until"):
        clock_offset_s(Clock(system="gps"), late)
    assert clock_offset_s(Clock(system="utc", epoch=late), late) == 0.0


def test_teme_to_j2000_matches_vallados_example():
    """Vallado, *Fundamentals of Astrodynamics*, example 3-15 (2004-04-06 07:51:28.386 UTC)."""
    M = teme_to_j2000(datetime(2004, 4, 6, 7, 51, 28, 386009, tzinfo=UTC))
    r_teme = np.array([5094.18016210, 6127.64465950, 6380.34453270])  # km
    r_j2000 = np.array([5102.50895790, 6123.01140070, 6378.13692820])
    np.testing.assert_allclose(M @ r_teme, r_j2000, atol=2e-3)  # 2 m of 10 000 km
    np.testing.assert_allclose(M @ M.T, np.eye(3), atol=1e-14)


def test_a_config_without_conversions_serialises_as_before(twou_data):
    from schemas.loader import load_mission

    cfg = load_mission(MISSIONS / "lime.yaml").translator_config.model_dump(mode="json")
    assert set(cfg) == {"columns", "n_wheels", "wheel_max_speed_rad_s", "battery_capacity_J",
                        "battery_soc", "battery_ocv_V", "battery_internal_resistance_ohm"}
    assert set(cfg["columns"][0]) == {"column", "signal", "unit", "si_factor", "valid_min",
                                      "valid_max", "unit_spellings"}
    twou = mission_with(twou_data, lambda d: None).translator_config
    assert twou.quaternion is not None and twou.clock is not None
    assert twou.mounting == {"magnetometer": (0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0)}
