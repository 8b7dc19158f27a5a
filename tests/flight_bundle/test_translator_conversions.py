"""The translator's conversions: quaternions, integer decodings, states, clocks, partial records.

Property tests (hypothesis) check the quaternion -> MRP map against rotation matrices built
independently from each convention's definition, and the integer decodings against Python's
own two's complement; the rest checks every conversion of ``missions/twou.yaml`` and each bad
input's message by the column it names.
"""

from __future__ import annotations

import copy
import math
from datetime import UTC, datetime

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flight_bundle.conversions import ColumnError, Decoding, mrp_from_quaternion_columns
from flight_bundle.runtime import refusal_reason
from flight_bundle.translator import Translator, dcm_from_mrp_columns
from schemas.conversions import QuaternionConvention, quaternion_matrix
from schemas.errors import ConfigError, TelemetryError
from schemas.frames import teme_to_j2000
from tests.conftest import MISSIONS

EPOCH = datetime(2025, 6, 1, tzinfo=UTC)


# -- rotations, from the conventions' definitions ---------------------------------------------


def _cross(v):
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def hamilton_matrix(q):
    """The rotation ``v -> q v q*`` of a Hamilton quaternion (w, x, y, z)."""
    w, v = q[0], np.asarray(q[1:])
    return (w * w - v @ v) * np.eye(3) + 2 * np.outer(v, v) + 2 * w * _cross(v)


def jpl_matrix(q):
    """JPL (Shuster; Trawny & Roumeliotis eq. 62): C(q) = (2w^2 - 1) I - 2 w [v x] + 2 v v^T."""
    w, v = q[0], np.asarray(q[1:])
    return (2 * w * w - 1) * np.eye(3) - 2 * w * _cross(v) + 2 * np.outer(v, v)


def dcm_of_mrp(sigma):
    return np.array(dcm_from_mrp_columns(np.asarray(sigma, dtype=float))).reshape(3, 3)


unit_quaternions = st.lists(st.floats(-1, 1, allow_nan=False), min_size=4, max_size=4).filter(
    lambda v: np.linalg.norm(v) > 0.1).map(lambda v: np.asarray(v) / np.linalg.norm(v))
conventions = st.tuples(st.sampled_from(["scalar_first", "scalar_last", "vector_only"]),
                        st.sampled_from(["hamilton", "jpl"]),
                        st.sampled_from(["body_to_reference", "reference_to_body"]))


def reported(q_wxyz, order):
    """The components as an ADCS of ``order`` writes the quaternion (w, x, y, z)."""
    w, x, y, z = q_wxyz
    if order == "scalar_first":
        return np.array([w, x, y, z])
    if order == "vector_only":
        s = 1.0 if w >= 0 else -1.0  # the scalar is rebuilt non-negative
        return np.array([s * x, s * y, s * z, np.nan])
    return np.array([x, y, z, w])


@settings(max_examples=300, deadline=None)
@given(q=unit_quaternions, conv=conventions)
def test_quaternion_to_mrp_is_the_declared_rotation(q, conv):
    order, product, direction = conv
    M = (hamilton_matrix if product == "hamilton" else jpl_matrix)(q)
    # M is [R B] for body_to_reference (it takes body components to reference components)
    BN = M.T if direction == "body_to_reference" else M
    convention = QuaternionConvention(order=order, product=product, direction=direction, frame="J2000")
    A = quaternion_matrix(convention, EPOCH)
    sigma = mrp_from_quaternion_columns(reported(q, order)[:, None], A, order == "vector_only")[:, 0]
    assert np.linalg.norm(sigma) <= 1.0 + 1e-12  # the shadow-set switch
    # a rebuilt scalar sqrt(1 - |v|^2) near 180 deg keeps only half the digits
    atol = 1e-6 if order == "vector_only" else 1e-9
    np.testing.assert_allclose(dcm_of_mrp(sigma), BN, atol=atol)
    # -q is the same rotation: the same short MRPs (at 180 deg both sets have |sigma| = 1)
    minus = mrp_from_quaternion_columns(-reported(q, order)[:, None], A, order == "vector_only")[:, 0]
    if order != "vector_only":  # (a vector part alone cannot be negated: its scalar is >= 0)
        np.testing.assert_allclose(dcm_of_mrp(minus), BN, atol=atol)
        if abs(q[0]) > 1e-6:
            np.testing.assert_allclose(minus, sigma, atol=1e-9)


@settings(max_examples=200, deadline=None)
@given(q=unit_quaternions)
def test_hamilton_body_to_reference_and_jpl_reference_to_body_agree(q):
    def sigma(product, direction):
        A = quaternion_matrix(QuaternionConvention(order="scalar_first", product=product,
                                                   direction=direction, frame="J2000"), EPOCH)
        return mrp_from_quaternion_columns(q[:, None], A, False)[:, 0]

    np.testing.assert_allclose(sigma("hamilton", "body_to_reference"), sigma("jpl", "reference_to_body"),
                               atol=1e-12)
    # the other direction is the inverse rotation: the opposite MRPs
    np.testing.assert_allclose(sigma("hamilton", "reference_to_body"),
                               -sigma("hamilton", "body_to_reference"), atol=1e-12)


@settings(max_examples=100, deadline=None)
@given(q=unit_quaternions)
def test_a_teme_quaternion_is_rotated_to_j2000(q):
    BR = hamilton_matrix(q).T  # Hamilton body_to_reference, R = TEME
    RN = teme_to_j2000(EPOCH).T
    A = quaternion_matrix(QuaternionConvention(order="scalar_first", product="hamilton",
                                               direction="body_to_reference", frame="TEME"), EPOCH)
    sigma = mrp_from_quaternion_columns(q[:, None], A, False)[:, 0]
    np.testing.assert_allclose(dcm_of_mrp(sigma), BR @ RN, atol=1e-9)
    assert not np.allclose(BR @ RN, BR, atol=1e-6)  # 25 years of precession is not nothing


@settings(max_examples=200, deadline=None)
@given(sigma=st.lists(st.floats(-3, 3, allow_nan=False), min_size=3, max_size=3))
def test_mrp_round_trip_through_the_writers_quaternion(sigma):
    """Twin MRPs (any set) -> the quaternion the ADCS reports -> MRPs: the same rotation."""
    from pipeline.telemetry_writer import _reported_quaternion
    from schemas.telemetry import QuaternionConfig, TranslatorConfig

    sigma = np.asarray(sigma)
    for order in ("scalar_first", "scalar_last", "vector_only"):
        conv = QuaternionConvention(order=order, product="jpl", direction="body_to_reference",
                                    frame="J2000")
        A = quaternion_matrix(conv, EPOCH)
        cfg = TranslatorConfig.model_construct(quaternion=QuaternionConfig(
            order=order, matrix=tuple(A.ravel()), norm_tolerance=0.05))
        c = _reported_quaternion(sigma, cfg)
        c4 = np.append(c, np.nan) if order == "vector_only" else c
        back = mrp_from_quaternion_columns(c4[:, None], A, order == "vector_only")[:, 0]
        np.testing.assert_allclose(dcm_of_mrp(back), dcm_of_mrp(sigma),
                                   atol=1e-6 if order == "vector_only" else 1e-9)


# -- integer decodings ------------------------------------------------------------------------


@settings(max_examples=300, deadline=None)
@given(bits=st.integers(2, 32), data=st.data())
def test_signed_decoding_reads_both_the_signed_and_the_unsigned_spelling(bits, data):
    n = data.draw(st.integers(-(1 << (bits - 1)), (1 << (bits - 1)) - 1))
    decode = Decoding(bits=bits, signed=True)
    assert decode(float(n)) == n
    unsigned = n & ((1 << bits) - 1)  # what a decoder reading it unsigned hands over
    assert decode(float(unsigned)) == n
    assert decode.encode(n) == unsigned


@settings(max_examples=200, deadline=None)
@given(bits=st.integers(2, 32), data=st.data())
def test_unsigned_decoding_round_trips(bits, data):
    n = data.draw(st.integers(0, (1 << bits) - 1))
    decode = Decoding(bits=bits, signed=False)
    assert decode(float(n)) == n
    assert decode(float(decode.encode(n))) == n


def test_sign_extension_of_a_12_bit_field():
    d = Decoding.of("int12")
    assert [d(v) for v in (4095.0, 2048.0, 2047.0, 0.0, -5.0)] == [-1.0, -2048.0, 2047.0, 0.0, -5.0]
    with pytest.raises(ColumnError, match="integer decoding int12 of a float"):
        d(12.5)
    with pytest.raises(ColumnError, match="does not fit the 12-bit field"):
        d(4096.0)
    assert Decoding.of("uint8")(255.0) == 255.0 and Decoding.of("uint8")(-1.0) == 255.0


# -- the 2U's telemetry -----------------------------------------------------------------------


@pytest.fixture(scope="module")
def twou_data():
    from schemas.loader import compose

    return compose(MISSIONS / "twou.yaml")


def twou(data, edit=None):
    from schemas.mission import MissionConfig

    data = copy.deepcopy(data)
    if edit is not None:
        edit(data)
    return MissionConfig.model_validate(data)


@pytest.fixture(scope="module")
def mission(twou_data):
    return twou(twou_data)


def translator_of(mission):
    return Translator(mission.translator_config, mission.observation_spec)


GPS_AT_EPOCH = 1432771218.0  # 2025-06-01T00:00:00Z in GPS seconds (TAI - UTC 37 s, GPS 18 s ahead)


def record(**changes) -> dict:
    """A 2U record at 10 min past the orbit epoch: attitude 90 deg about z, 1200 rpm wheels..."""
    c, s = math.cos(math.pi / 4), math.sin(math.pi / 4)
    rec = {
        "obc_gps_time": GPS_AT_EPOCH + 600.0,
        "adcs_q_s": c, "adcs_q_x": 0.0, "adcs_q_y": 0.0, "adcs_q_z": s,
        "adcs_gyro_x": 0.5, "adcs_gyro_y": -0.25, "adcs_gyro_z": 0.0,
        "rw_x_count": 2400.0, "rw_y_count": 65535.0 - 599.0, "rw_z_count": 0.0,
        "eps_vbat_mv": 7400.0, "eps_ibat_ma": 0.0, "eps_soc_pct": 50.0,
        "eps_tbat_raw": 800.0, "obc_temp": 21.0,
        "mag_x_nt": 1000.0, "mag_y_nt": -2000.0, "mag_z_nt": 3000.0,
        "adcs_eclipse": 1.0,
    }
    rec.update(changes)
    return rec


def test_the_2u_record_translates_through_every_conversion(mission):
    tr = translator_of(mission)
    t = tr.translate(record())
    obs = dict(zip(mission.observation_spec.names, t.observation, strict=True))
    assert t.time_s == pytest.approx(600.0, abs=1e-6)  # GPS time -> seconds since the orbit epoch
    # Hamilton body-to-reference, 90 deg about z: [BN] is a -90 deg frame turn... sigma_3 = tan(22.5 deg)
    assert obs["sigma_BN[2]"] == pytest.approx(math.tan(math.pi / 8), abs=1e-12)
    assert obs["omega_BN_B[0]"] == pytest.approx(0.5, rel=1e-12)  # 0.5 deg/s over a 1 deg/s scale
    assert obs["wheel_speed_fraction[0]"] == pytest.approx(1200.0 / 6500.0, rel=1e-12)  # 2400 x 0.5 rpm
    assert obs["wheel_speed_fraction[1]"] == pytest.approx(-300.0 / 6500.0, rel=1e-12)  # int16 of 64936
    assert obs["battery_charge_fraction"] == pytest.approx(0.5, abs=1e-12)  # the EPS's 50 %
    assert obs["eclipse"] == 1.0
    assert t.telemetry["rw_y_count"] == -300.0  # carried in its declared unit, rpm
    assert t.telemetry["eps_tbat_raw"] == pytest.approx(0.372434 * 800 - 273.15, abs=1e-9)  # degC
    assert t.telemetry["obc_temp"] == 21.0
    # the magnetometer is turned 90 deg about z: its x axis is body +y
    np.testing.assert_allclose(tr.derivation._mounted(t.signals, "B_B"), [2000.0e-9, 1000.0e-9, 3000.0e-9])


def test_housekeeping_never_reaches_the_policy(mission):
    tr = translator_of(mission)
    a = tr.translate(record()).observation
    b = tr.translate(record(obc_temp=80.0, eps_tbat_raw=900.0, mag_x_nt=-40000.0)).observation
    np.testing.assert_array_equal(a, b)


def test_a_signed_current_corrects_the_voltage_its_way(twou_data):
    def no_soc(d):
        del d["telemetry"]["columns"]["eps_soc_pct"]

    m = twou(twou_data, no_soc)
    tr = translator_of(m)
    R = m.battery.internal_resistance
    # discharging 1 A (positive: discharging_positive) drops the terminal voltage below the OCV
    obs = tr.translate(record(eps_vbat_mv=(7.4 - R) * 1e3, eps_ibat_ma=1000.0)).observation
    assert obs[m.observation_spec.index("battery_charge_fraction")] == pytest.approx(0.5, abs=1e-9)
    obs = tr.translate(record(eps_vbat_mv=(7.4 + R) * 1e3, eps_ibat_ma=-1000.0)).observation
    assert obs[m.observation_spec.index("battery_charge_fraction")] == pytest.approx(0.5, abs=1e-9)


def test_a_current_direction_from_a_raw_threshold(twou_data):
    def threshold(d):
        cols = d["telemetry"]["columns"]
        del cols["eps_soc_pct"]
        cols["eps_ibat_ma"] = {"quantity": "current", "unit": "mA", "decode": "uint16",
                               "scale": 14.662757, "feeds": "battery_current"}
        cols["eps_idir"] = {"quantity": "dimensionless", "feeds": "battery_current_direction",
                            "threshold": {"at": 512, "above": "discharging", "below": "charging"}}

    m = twou(twou_data, threshold)
    tr = translator_of(m)
    R = m.battery.internal_resistance
    i = 68 * 14.662757e-3  # [A] 68 counts
    soc = m.observation_spec.index("battery_charge_fraction")
    assert tr.translate(record(eps_vbat_mv=(7.4 - i * R) * 1e3, eps_ibat_ma=68.0, eps_idir=700.0)
                        ).observation[soc] == pytest.approx(0.5, abs=1e-9)
    assert tr.translate(record(eps_vbat_mv=(7.4 + i * R) * 1e3, eps_ibat_ma=68.0, eps_idir=3.0)
                        ).observation[soc] == pytest.approx(0.5, abs=1e-9)


def test_a_remaining_capacity_in_mah_and_a_capacity_in_ah(twou_data):
    def remaining(d):
        cols = d["telemetry"]["columns"]
        del cols["eps_soc_pct"]
        cols["eps_cap_mah"] = {"quantity": "charge", "unit": "mA*h", "feeds": "battery_charge_remaining"}

    m = twou(twou_data, remaining)
    assert m.battery.capacity == pytest.approx(2.6 * 3600 * 7.2)  # 2.6 A*h at 7.2 V nominal
    obs = translator_of(m).translate(record(eps_cap_mah=1950.0)).observation
    assert obs[m.observation_spec.index("battery_charge_fraction")] == pytest.approx(0.75, rel=1e-12)


def refused(tr, rec) -> TelemetryError:
    with pytest.raises(TelemetryError) as info:
        tr.translate(rec)
    return info.value


def test_bad_inputs_name_their_column(mission):
    tr = translator_of(mission)
    err = refused(tr, record(rw_x_count="fast"))
    assert "column 'rw_x_count'" in str(err) and "scale 0.5 and offset 0 apply to a number" in str(err)
    err = refused(tr, record(rw_y_count=12.5))
    assert "column 'rw_y_count'" in str(err) and "integer decoding int16 of a float" in str(err)
    assert refusal_reason(err) == "bad_integer"
    err = refused(tr, record(adcs_eclipse=7.0))
    assert "column 'adcs_eclipse'" in str(err) and "not one of the declared states" in str(err)
    err = refused(tr, record(eps_tbat_raw=2000.0))  # 471.7 degC: a failed sensor
    assert "column 'eps_tbat_raw'" in str(err) and "outside the valid range [-40, 85] degC" in str(err)
    err = refused(tr, {**record(), "units": {"rw_x_count": "rpm"}})
    assert "column 'rw_x_count'" in str(err) and "carries raw counts" in str(err)


def test_a_zero_or_far_from_unit_quaternion_refuses_the_record(mission):
    tr = translator_of(mission)
    err = refused(tr, record(adcs_q_s=0.0, adcs_q_z=0.0))
    assert "all zero (the attitude estimator is off?)" in str(err)
    assert "adcs_q_s" in str(err) and refusal_reason(err) == "bad_quaternion"
    err = refused(tr, record(adcs_q_s=0.5, adcs_q_z=0.5))
    assert "norm is 0.7071, beyond 1 +- 0.05" in str(err)
    tr.translate(record(adcs_q_s=0.71, adcs_q_z=0.71))  # 0.4 % off: normalised


def test_an_unknown_eclipse_voids_the_signal(mission):
    tr = translator_of(mission)
    err = refused(tr, record(adcs_eclipse=-1.0))
    assert "signal eclipse is void: column 'adcs_eclipse' reads -1.0 (unknown)" in str(err)
    assert refusal_reason(err) == "void_signal"


def test_a_validity_flag_voids_its_signals(twou_data):
    def flag(d):
        d["telemetry"]["columns"]["adcs_gyro_ok"] = {
            "quantity": "dimensionless", "feeds": "validity", "states": {0: "invalid", 1: "valid"},
            "voids": ["omega_BN_B"]}

    tr = translator_of(twou(twou_data, flag))
    tr.translate(record(adcs_gyro_ok=1.0))
    err = refused(tr, record(adcs_gyro_ok=0.0))
    assert "signal omega_BN_B is void: voided by the flag 'adcs_gyro_ok'" in str(err)


def test_partial_records_use_fresh_values_and_name_stale_ones(twou_data):
    def ages(d):
        for c in ("adcs_gyro_x", "adcs_gyro_y", "adcs_gyro_z"):
            d["telemetry"]["columns"][c]["max_age"] = "90 s"

    tr = translator_of(twou(twou_data, ages))
    gyro = ("adcs_gyro_x", "adcs_gyro_y", "adcs_gyro_z")
    first = tr.translate(record())
    partial = {k: v for k, v in record(obc_gps_time=GPS_AT_EPOCH + 660.0).items() if k not in gyro}
    second = tr.translate(partial)  # 60 s later, no gyro: the held rates
    np.testing.assert_array_equal(second.observation, first.observation)
    assert "adcs_gyro_x" not in second.telemetry  # carried only as received
    late = {**partial, "obc_gps_time": GPS_AT_EPOCH + 800.0}
    err = refused(tr, late)
    assert "signal omega_BN_B[0] (column 'adcs_gyro_x') is stale: its latest value is 200 s old, " \
           "max_age 90 s" in str(err)
    assert refusal_reason(err) == "stale_signal"
    # a housekeeping column with max_age may be absent without a refusal; one without may not
    tr.translate({k: v for k, v in record(obc_gps_time=GPS_AT_EPOCH + 900.0).items() if k != "obc_temp"})
    err = refused(tr, {k: v for k, v in record().items() if k != "eps_tbat_raw"})
    assert "column 'eps_tbat_raw' (housekeeping" in str(err) and "missing from the record" in str(err)


def test_a_signal_never_received_is_named_missing(twou_data):
    def ages(d):
        d["telemetry"]["columns"]["adcs_gyro_x"]["max_age"] = "90 s"

    tr = translator_of(twou(twou_data, ages))
    err = refused(tr, {k: v for k, v in record().items() if k != "adcs_gyro_x"})
    assert "signal omega_BN_B[0] (column 'adcs_gyro_x') is missing: no value received yet" in str(err)


def test_an_uptime_reset_is_detected_and_said(twou_data):
    def uptime(d):
        d["telemetry"]["clock"] = {"system": "uptime", "scale": "ms"}
        d["telemetry"]["columns"]["obc_gps_time"]["quantity"] = "time"

    tr = translator_of(twou(twou_data, uptime))
    assert tr.translate(record(obc_gps_time=1_000_000.0)).time_s == pytest.approx(1000.0)
    assert tr.translate(record(obc_gps_time=1_300_000.0)).time_s == pytest.approx(1300.0)
    after = tr.translate(record(obc_gps_time=50_000.0))  # the counter went back: a reboot
    assert after.time_s == pytest.approx(1350.0)
    assert after.notes and "uptime reset: column 'obc_gps_time' went from 1300 s back to 50 s" \
        in after.notes[0] and "last good time 1300 s plus 50 s" in after.notes[0]
    assert tr.translate(record(obc_gps_time=350_000.0)).time_s == pytest.approx(1650.0)


def test_the_reset_note_reaches_the_decision_record(mission, tmp_path):
    from flight_bundle.recommend import Recommender
    from flight_bundle.translator import Translation

    class Policy:
        action_names = ("drift", "charge", "desaturate")

        def probs(self, obs):
            return np.array([1.0, 0.0, 0.0])

    from schemas.bundle import AuthoritySettings

    rec = Recommender(Policy(), mission.observation_spec, {}, AuthoritySettings())
    t = Translation(time_s=1.0, observation=np.zeros(mission.observation_spec.size), telemetry={},
                    signals={}, notes=("uptime reset: ...",))
    assert rec.recommend(0, 1.0, t).decision["problems"] == ["uptime reset: ..."]


def test_check_refuses_an_unknown_quaternion_order_naming_the_columns(twou_data):
    def order(d):
        d["telemetry"]["attitude"]["quaternion"]["order"] = "wxyz"

    with pytest.raises(Exception) as info:
        twou(twou_data, order)
    text = str(info.value)
    assert "unknown quaternion order 'wxyz'" in text
    assert "adcs_q_s" in text and "scalar_first" in text


def test_check_refuses_a_scale_on_state_codes(twou_data):
    def scaled(d):
        d["telemetry"]["columns"]["adcs_eclipse"]["scale"] = 2.0

    with pytest.raises(Exception, match="a scale, offset or integer decoding applies to a numeric"):
        twou(twou_data, scaled)


def test_pipeline_check_names_the_column(tmp_path):
    from schemas.loader import load_mission

    text = (MISSIONS / "twou.yaml").read_text().replace("decode: int16, scale: 0.5, feeds: \"wheel_speed[1]\"",
                                                       "decode: int17x, scale: 0.5, feeds: \"wheel_speed[1]\"")
    path = MISSIONS / "twou.yaml"
    bad = tmp_path / "twou.yaml"
    bad.write_text(text)
    (tmp_path / "base").symlink_to(path.parent / "base")
    with pytest.raises(ConfigError) as info:
        load_mission(bad)
    assert "telemetry.columns.rw_y_count.decode" in str(info.value)
    assert "unknown integer decoding 'int17x'" in str(info.value)


def test_two_beacon_types_each_carrying_half_the_signals(twou_data):
    """Beacon A carries the attitude, beacon B the power: after one of each, every record of
    either type is translated with the other's latest values."""
    attitude = ("adcs_q_s", "adcs_q_x", "adcs_q_y", "adcs_q_z", "adcs_gyro_x", "adcs_gyro_y",
                "adcs_gyro_z", "adcs_eclipse")

    def ages(d):
        for name, col in d["telemetry"]["columns"].items():
            if name != "obc_gps_time":
                col["max_age"] = "300 s"

    tr = translator_of(twou(twou_data, ages))
    full = record()
    a = {k: v for k, v in full.items() if k in attitude or k == "obc_gps_time"}
    b = {k: v for k, v in full.items() if k not in attitude}
    err = refused(tr, a)  # the power signals were never received
    assert "signal battery_soc (column 'eps_soc_pct') is missing" in str(err)
    first = tr.translate({**b, "obc_gps_time": GPS_AT_EPOCH + 660.0})  # A's values held
    second = tr.translate({**a, "obc_gps_time": GPS_AT_EPOCH + 720.0})  # B's values held
    np.testing.assert_array_equal(first.observation, second.observation)
    np.testing.assert_array_equal(first.observation, translator_of(twou(twou_data)).translate(full).observation)


def test_an_empty_csv_cell_is_a_column_the_row_does_not_carry(twou_data):
    from flight_bundle.records import csv_records

    def ages(d):
        d["telemetry"]["columns"]["adcs_gyro_x"]["max_age"] = "90 s"

    tr = translator_of(twou(twou_data, ages))
    names = list(record())
    rows = [",".join(repr(float(v)) for v in record().values()),
            ",".join("" if n == "adcs_gyro_x" else repr(float(v))
                     for n, v in record(obc_gps_time=GPS_AT_EPOCH + 660.0).items())]
    first, second = [r for r in csv_records([",".join(names), *rows])]
    assert "adcs_gyro_x" not in second
    first_obs = tr.translate(first).observation
    np.testing.assert_array_equal(tr.translate(second).observation, first_obs)
