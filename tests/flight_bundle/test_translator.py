"""The translator: named columns -> SI -> derived features; every bad column refused by name."""

from __future__ import annotations

import math

import numpy as np
import pytest

from flight_bundle.records import csv_records
from flight_bundle.translator import (
    Translator,
    dcm_from_mrp_columns,
    dcm_from_rpy,
    mrp_from_rpy_columns,
    rpy_from_dcm,
)
from schemas.errors import TelemetryError


@pytest.fixture(scope="module")
def translator(lime):
    return Translator(lime.translator_config, lime.observation_spec)


def good_record() -> dict:
    return {
        "TIME_S": 600.0,
        "ADCS_EST_ROLL": 0.0, "ADCS_EST_PITCH": 0.0, "ADCS_EST_YAW": 90.0,
        "ADCS_RATE_X": 0.25, "ADCS_RATE_Y": -0.5, "ADCS_RATE_Z": 0.0,
        "GPS_POS_X": 6878.0, "GPS_POS_Y": 0.0, "GPS_POS_Z": 0.0,
        "GPS_VEL_X": 0.0, "GPS_VEL_Y": 4.7, "GPS_VEL_Z": 5.9,
        "RW1_SPEED": 3000.0, "RW2_SPEED": -1500.0, "RW3_SPEED": 600.0,
        "EPS_BATT_V": 7.4, "EPS_BATT_I": 0.0, "EPS_BATT_DIR": 1.0,
        "CSS_SUN_X": 0.6, "CSS_SUN_Y": 0.0, "CSS_SUN_Z": -0.8,
    }


def obs_of(translator, record) -> dict[str, float]:
    t = translator.translate(record)
    return dict(zip(translator.spec.names, t.observation, strict=True))


def test_known_values(translator):
    obs = obs_of(translator, good_record())
    # yaw of 90 deg about z: q = (cos 45, 0, 0, sin 45), sigma_3 = tan(90 deg / 4) = 0.41421
    assert obs["sigma_BN[2]"] == pytest.approx(math.tan(math.pi / 8), abs=1e-12)
    assert obs["sigma_BN[0]"] == pytest.approx(0.0, abs=1e-12)
    # 0.25 deg/s over the 5 deg/s scale
    assert obs["omega_BN_B[0]"] == pytest.approx(0.05, rel=1e-12)
    assert obs["r_BN_N[0]"] == pytest.approx(6878.0 / 7000.0, rel=1e-12)
    assert obs["v_BN_N[2]"] == pytest.approx(5.9 / 8.0, rel=1e-12)
    # 7.4 V on the lime curve with no current is 50 % charge
    assert obs["battery_charge_fraction"] == pytest.approx(0.5, abs=1e-12)
    # 3000 rpm of a 6000 rpm wheel
    assert obs["wheel_speed_fraction[0]"] == pytest.approx(0.5, rel=1e-12)
    assert obs["wheel_speed_fraction[1]"] == pytest.approx(-0.25, rel=1e-12)


def test_battery_voltage_is_corrected_for_the_internal_resistance(translator):
    rec = good_record()
    # discharging 2 A through 0.15 ohm drops the terminal voltage by 0.3 V below the OCV of 7.4 V
    rec.update(EPS_BATT_V=7.1, EPS_BATT_I=2000.0, EPS_BATT_DIR=-1.0)
    assert obs_of(translator, rec)["battery_charge_fraction"] == pytest.approx(0.5, abs=1e-12)
    rec.update(EPS_BATT_V=7.7, EPS_BATT_DIR=1.0)  # charging: terminal 0.3 V above the OCV
    assert obs_of(translator, rec)["battery_charge_fraction"] == pytest.approx(0.5, abs=1e-12)
    rec.update(EPS_BATT_DIR=0.5)
    with pytest.raises(TelemetryError, match=r"expected \+1 \(charging\) or -1"):
        translator.translate(rec)


def test_dcm_rpy_mrp_round_trip():
    rng = np.random.default_rng(1)
    for _ in range(200):
        roll, yaw = rng.uniform(-math.pi, math.pi, 2)
        pitch = rng.uniform(-math.pi / 2 + 1e-3, math.pi / 2 - 1e-3)
        BN = dcm_from_rpy(roll, pitch, yaw)
        assert np.allclose(BN @ BN.T, np.eye(3), atol=1e-12)
        assert np.allclose(rpy_from_dcm(BN), (roll, pitch, yaw), atol=1e-9)
        sigma = np.array(mrp_from_rpy_columns(np.array([roll, pitch, yaw])))
        assert np.linalg.norm(sigma) <= 1 + 1e-12
        assert np.allclose(np.reshape(dcm_from_mrp_columns(sigma), (3, 3)), BN, atol=1e-12)
    # Schaub & Junkins: R1(roll) alone is [[1,0,0],[0,c,s],[0,-s,c]]
    assert np.allclose(dcm_from_rpy(0.3, 0, 0), [[1, 0, 0], [0, math.cos(0.3), math.sin(0.3)],
                                                [0, -math.sin(0.3), math.cos(0.3)]])


def test_column_order_does_not_matter(translator):
    """Misaligned columns cannot happen: a shuffled record gives the same observation."""
    rec = good_record()
    shuffled = dict(reversed(list(rec.items())))
    assert np.array_equal(
        translator.translate(rec).observation, translator.translate(shuffled).observation
    )


def test_missing_and_renamed_columns_are_named(translator):
    rec = good_record()
    rec["RW2_SPD"] = rec.pop("RW2_SPEED")
    del rec["GPS_POS_Z"]
    with pytest.raises(TelemetryError) as info:
        translator.translate(rec)
    text = str(info.value)
    assert "column 'RW2_SPEED' (wheel_speed[1], rpm): missing from the record; the record " \
           "has 'RW2_SPD' instead (renamed?)" in text
    assert "column 'GPS_POS_Z' (r_BN_N[2], km): missing from the record" in text


def test_wrong_unit_header_is_refused(translator):
    rec = good_record()
    rec["units"] = {"RW1_SPEED": "rad/s", "EPS_BATT_V": "V"}
    with pytest.raises(TelemetryError, match=r"'RW1_SPEED' .* says its unit is 'rad/s', the "
                                             r"bundle expects 'rpm'"):
        translator.translate(rec)
    rec["units"] = {"RW1_SPEED": "rpm", "ADCS_RATE_X": "deg / s"}  # spacing is not a unit
    translator.translate(rec)


def test_out_of_range_and_non_finite_values(translator):
    rec = good_record()
    rec["EPS_BATT_V"] = 7400.0  # written in mV by mistake
    rec["ADCS_RATE_Z"] = float("nan")
    rec["RW3_SPEED"] = "fast"
    with pytest.raises(TelemetryError) as info:
        translator.translate(rec)
    text = str(info.value)
    assert "'EPS_BATT_V' (battery_voltage): 7400 V is outside the valid range [5, 9] V" in text
    assert "'ADCS_RATE_Z' (omega_BN_B[2]): value nan is not finite" in text
    assert "'RW3_SPEED' (wheel_speed[2]): expected a number in rpm, got 'fast'" in text


def test_ocv_outside_the_curve_is_refused(translator):
    rec = good_record()
    rec.update(EPS_BATT_V=5.0, EPS_BATT_I=0.0)
    with pytest.raises(TelemetryError, match="outside the battery's curve"):
        translator.translate(rec)


def test_not_a_mapping_is_refused(translator):
    with pytest.raises(TelemetryError, match="matched by name, never by position"):
        translator.translate(list(good_record().values()))  # type: ignore[arg-type]


def test_csv_units_header_and_misaligned_rows(translator):
    rec = good_record()
    names = list(rec)
    header = ",".join(f"{n} [rpm]" if n == "RW1_SPEED" else f"{n} [rad/s]" if n == "RW2_SPEED"
                      else n for n in names)
    row = ",".join(str(rec[n]) for n in names)
    out = list(csv_records(iter([header + "\n", row + "\n", row + ",1\n"])))
    with pytest.raises(TelemetryError, match="'RW2_SPEED' .* says its unit is 'rad/s'"):
        translator.translate(out[0])
    assert isinstance(out[1], TelemetryError) and "misaligned" in str(out[1])


def test_sun_sensor_columns_feed_sun_B_and_zero_reads_as_umbra(translator):
    obs = obs_of(translator, good_record())
    assert [obs[f"sun_B[{i}]"] for i in range(3)] == [0.6, 0.0, -0.8]
    dark = good_record() | {"CSS_SUN_X": 0.0, "CSS_SUN_Y": 0.0, "CSS_SUN_Z": 0.0}
    assert [obs_of(translator, dark)[f"sun_B[{i}]"] for i in range(3)] == [0.0, 0.0, 0.0]
    with pytest.raises(TelemetryError, match="CSS_SUN_Z"):
        translator.translate(good_record() | {"CSS_SUN_Z": -1.5})
