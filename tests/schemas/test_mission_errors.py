"""Every bad mission input gives one clear message naming file, field, expectation, finding."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import pytest

from schemas.errors import ConfigError
from schemas.loader import load_mission
from tests.conftest import MISSIONS

LIME = (MISSIONS / "lime.yaml").read_text()
#: The battery line as lime.yaml writes it (the twin's tuning changes the number, not the form).
CAPACITY = re.search(r'capacity: "[^"]+"', LIME).group(0)


def write(tmp_path: Path, text: str, name: str = "sat.yaml") -> Path:
    shutil.copytree(MISSIONS / "base", tmp_path / "base", dirs_exist_ok=True)
    path = tmp_path / name
    path.write_text(text)
    return path


def problems(path: Path, overrides=()) -> list[str]:
    with pytest.raises(ConfigError) as info:
        load_mission(path, overrides)
    return [str(p) for p in info.value.problems]


def edited(old: str, new: str) -> str:
    assert old in LIME, f"test fixture out of date: {old!r} not in lime.yaml"
    return LIME.replace(old, new, 1)


def test_missing_unit(tmp_path):
    path = write(tmp_path, edited(CAPACITY, 'capacity: "20"'))
    assert problems(path) == [
        f'{path}: battery.capacity: expected an energy like "20 W*h", got "20" (no unit)'
    ]


def test_wrong_dimension(tmp_path):
    path = write(tmp_path, edited('mass: "4 kg"', 'mass: "4 s"'))
    (msg,) = problems(path)
    assert msg.startswith(f"{path}: spacecraft.mass: expected a mass like \"4 kg\", got \"4 s\"")
    assert 'unit "s" is not a mass' in msg


def test_negative_where_positive_needed(tmp_path):
    path = write(tmp_path, edited(CAPACITY, 'capacity: "-20 W*h"'))
    assert problems(path) == [
        f'{path}: battery.capacity: expected a positive energy like "20 W*h", got "-20 W*h"'
    ]


def test_zero_where_positive_needed(tmp_path):
    path = write(tmp_path, edited('max_dipole: "0.2 A*m**2"', 'max_dipole: "0 A*m**2"'))
    (msg,) = problems(path)
    assert "magnetorquers[0].max_dipole: expected a positive dipole" in msg


def test_unknown_key_did_you_mean(tmp_path):
    path = write(tmp_path, edited(CAPACITY, 'capcity: "20 W*h"'))
    (msg,) = problems(path)  # the "capacity is missing" that follows from it is not repeated
    assert f"{path}: battery.capcity: unknown key 'capcity'; did you mean 'capacity'?" in msg


def test_wrong_type(tmp_path):
    path = write(tmp_path, edited("n_envs: 64", "n_envs: many"))
    (msg,) = problems(path)
    assert msg.startswith(f"{path}: train.n_envs: input should be a valid integer")
    assert msg.endswith('got "many"')


def test_wheel_axis_not_unit(tmp_path):
    path = write(tmp_path, edited("axis_B: [0, 1, 0], inertia", "axis_B: [0, 2, 0], inertia"))
    (msg,) = problems(path)
    assert "reaction_wheels[1].axis_B: expected a unit vector, got [0.0, 2.0, 0.0]" in msg
    assert "did you mean [0.0000, 1.0000, 0.0000]?" in msg


def test_nearly_unit_axis_is_normalised(tmp_path):
    path = write(tmp_path, edited("axis_B: [1, 0, 0], inertia", "axis_B: [0.9999, 0, 0], inertia"))
    assert load_mission(path).reaction_wheels[0].axis_B == (1.0, 0.0, 0.0)


def test_wheels_cannot_control_three_axes(tmp_path):
    path = write(tmp_path, edited("axis_B: [0, 0, 1], inertia", "axis_B: [0, 1, 0], inertia"))
    (msg,) = problems(path)
    assert "reaction_wheels: the wheels cannot control all three axes" in msg
    assert "span only 2 dimension(s)" in msg


def test_telemetry_signal_fed_twice(tmp_path):
    text = edited('feeds: "wheel_speed[2]"', 'feeds: "wheel_speed[1]"')
    msgs = problems(write(tmp_path, text))
    assert any(
        "telemetry.columns.RW3_SPEED.feeds: signal 'wheel_speed[1]' is fed twice, by columns "
        "'RW2_SPEED' and 'RW3_SPEED'" in m
        for m in msgs
    )
    assert any("no column feeds wheel_speed[2]" in m for m in msgs)


def test_telemetry_column_given_twice(tmp_path):
    path = write(tmp_path, edited("    RW3_SPEED:", "    RW2_SPEED:"))
    (msg,) = problems(path)
    assert "malformed YAML: line" in msg and "key 'RW2_SPEED' appears twice" in msg


def test_telemetry_unit_incompatible(tmp_path):
    path = write(tmp_path, edited("{quantity: voltage, unit: V,", "{quantity: voltage, unit: mA,"))
    (msg,) = problems(path)
    assert "telemetry.columns.EPS_BATT_V: unit 'mA' is incompatible with quantity 'voltage'" in msg


def test_telemetry_quantity_disagrees_with_signal(tmp_path):
    text = edited(
        'RW1_SPEED:       {quantity: angular_velocity, unit: rpm, feeds: "wheel_speed[0]"',
        'RW1_SPEED:       {quantity: angle, unit: deg, feeds: "wheel_speed[0]"',
    )
    (msg,) = problems(write(tmp_path, text))
    assert "RW1_SPEED.quantity: signal 'wheel_speed[0]' carries angular_velocity" in msg


def test_malformed_yaml(tmp_path):
    path = write(tmp_path, edited("battery:\n", "battery:\n  - [\n"))
    (msg,) = problems(path)
    assert msg.startswith(f"{path}: malformed YAML: line ")


def test_missing_file(tmp_path):
    (msg,) = problems(tmp_path / "nope.yaml")
    assert msg == f"{tmp_path / 'nope.yaml'}: mission file not found"


def test_all_problems_in_one_report(tmp_path):
    text = edited(CAPACITY, 'capacity: "20"').replace('mass: "4 kg"', 'mass: "4 s"')
    msgs = problems(write(tmp_path, text))
    assert len(msgs) == 2
    assert {m.split(": ")[1] for m in msgs} == {"battery.capacity", "spacecraft.mass"}


def test_bad_override_did_you_mean(lime_path):
    (msg,) = problems(lime_path, ["train.timestep=5"])
    assert msg == (
        "override: train.timestep: unknown key 'timestep' under 'train'; "
        "did you mean 'train.timesteps'?"
    )


def test_override_without_unit(lime_path):
    (msg,) = problems(lime_path, ["battery.capacity=10"])
    assert msg.endswith('battery.capacity: expected an energy like "20 W*h", got 10 (no unit)')
