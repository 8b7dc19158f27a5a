"""The battery's charger limits (battery.charge_voltage, battery.charge_current)."""

from __future__ import annotations

import math

import pytest

from schemas.errors import ConfigError
from schemas.loader import load_mission


def _problems(path, overrides) -> list[str]:
    with pytest.raises(ConfigError) as info:
        load_mission(path, overrides)
    return [str(p) for p in info.value.problems]


def test_defaults_are_the_curves_top_and_no_current_limit(lime_path):
    b = load_mission(lime_path).battery
    assert b.charge_voltage is None and b.charge_current is None
    assert b.charge_voltage_V == b.ocv_curve[-1]
    assert b.charge_current_A == math.inf
    assert b.full_charge_fraction == 1.0


def test_declared_limits_and_the_fraction_they_fill(lime_path):
    b = load_mission(lime_path, ["battery.charge_voltage=8200 mV", "battery.charge_current=800 mA",
                                 "battery.initial_charge={low: 0.5, high: 0.7}"]).battery
    assert b.charge_voltage_V == pytest.approx(8.2)
    assert b.charge_current_A == pytest.approx(0.8)
    # lime's curve: 8.0 V at 0.9, 8.4 V at 1.0
    assert b.full_charge_fraction == pytest.approx(0.95)


def test_a_limit_below_the_starting_charge_names_the_field(lime_path):
    (msg,) = _problems(lime_path, ["battery.charge_voltage=8.2 V"])
    assert msg.startswith(f"{lime_path}: battery.charge_voltage: 8.2 V is below the open-circuit "
                          "voltage 8.4 V at initial_charge.high (1)")
    assert "hint:" in msg


@pytest.mark.parametrize(("override", "expect"), [
    ("battery.charge_current=-1 A", 'battery.charge_current: expected a positive current like '
                                    '"500 mA", got "-1 A"'),
    ("battery.charge_current=1 V", 'battery.charge_current: expected a current like "500 mA"'),
    ("battery.charge_voltage=8.5", 'battery.charge_voltage: expected a voltage like "7.4 V", '
                                   'got 8.5 (no unit)'),
])
def test_bad_limits_are_named(lime_path, override, expect):
    (msg,) = _problems(lime_path, [override])
    assert expect in msg
