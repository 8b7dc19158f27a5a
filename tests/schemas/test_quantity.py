"""Quantities: parsed with unyt, dimension-checked, stored in SI; bare numbers refused."""

from __future__ import annotations

import math

import pytest

from schemas.errors import UnitError
from schemas.quantity import parse_quantity, parse_vector, unit_factor


@pytest.mark.parametrize(
    ("text", "dimension", "si"),
    [
        ("4 kg", "mass", 4.0),
        ("20 W*h", "energy", 72000.0),
        ("6000 rpm", "angular_velocity", 6000 * 2 * math.pi / 60),
        ("550 km", "length", 550e3),
        ("51.6 deg", "angle", math.radians(51.6)),
        ("1 mN*m", "torque", 1e-3),
        ("2.6 A*h", "charge", 2.6 * 3600),
        ("182.5 day", "time", 182.5 * 86400),
        ("30000 nT", "magnetic_field", 3e-5),
        ("50 %", "dimensionless", 0.5),
        (0.28, "dimensionless", 0.28),
    ],
)
def test_parses_to_si(text, dimension, si):
    assert parse_quantity(text, dimension) == pytest.approx(si, rel=1e-12)


def test_bare_number_is_refused():
    with pytest.raises(UnitError, match=r'expected an energy like "20 W\*h", got "20" \(no unit\)'):
        parse_quantity("20", "energy")
    with pytest.raises(UnitError, match=r"got 20 \(no unit\)"):
        parse_quantity(20, "energy")


def test_wrong_dimension_names_both():
    with pytest.raises(UnitError, match=r'got "4 s" \(unit "s" is not a mass'):
        parse_quantity("4 s", "mass")


def test_unknown_unit():
    with pytest.raises(UnitError, match=r'unknown unit "blorb"'):
        parse_quantity("4 blorb", "mass")


def test_vector_forms_agree():
    a = parse_vector("[1, -0.5, 0.8] mN*m", "torque")
    b = parse_vector(["1 mN*m", "-0.5 mN*m", "0.8 mN*m"], "torque")
    assert a == pytest.approx(b)
    assert b == pytest.approx((1e-3, -5e-4, 8e-4))


def test_vector_length_checked():
    with pytest.raises(UnitError, match="got 2 components"):
        parse_vector("[1, 2] m", "length")


def test_unit_factor_for_telemetry():
    assert unit_factor("mA", "current") == pytest.approx(1e-3)
    assert unit_factor("deg/s", "angular_velocity") == pytest.approx(math.pi / 180)
    with pytest.raises(UnitError, match='is not a voltage'):
        unit_factor("mA", "voltage")
