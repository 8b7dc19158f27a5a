"""load_mission: Hydra composition, overrides on any field, SI values, derived specs."""

from __future__ import annotations

import math
import re
import textwrap

import pytest

from schemas.loader import load_mission


def test_lime_is_in_si(lime, lime_path):
    wh = float(re.search(r'capacity: "([\d.]+) W\*h"', lime_path.read_text()).group(1))
    assert lime.battery.capacity == pytest.approx(wh * 3600)  # 1 W*h = 3600 J
    assert lime.reaction_wheels[0].max_speed == pytest.approx(6000 * 2 * math.pi / 60)
    assert lime.orbit.keplerian["a"] == pytest.approx(6378136.6 + 500e3)
    assert lime.orbit.inclination == pytest.approx(math.radians(51.6))
    # The base file's control gains arrive through the defaults list.
    assert lime.control.max_slew_rate == pytest.approx(math.radians(1))


def test_box_inertia(lime):
    # Uniform box, I_xx = m (b^2 + c^2) / 12 (any dynamics text). LIME's long axis is z; the
    # values match the Basilisk reference's 0.00667 / 0.04187 kg m^2 with the axes permuted.
    assert lime.spacecraft.inertia_B.diagonal() == pytest.approx(
        [0.04186666666666667, 0.04186666666666667, 0.006666666666666668]
    )


def test_overrides_reach_any_field(lime_path):
    m = load_mission(
        lime_path,
        [
            'battery.capacity="10 W*h"',
            "train.timesteps=50000",  # present in the file
            "train.tensorboard=true",  # absent from the file: left at its default
            "validate.survival_episodes=3",
            "reaction_wheels.1.max_speed=5000 rpm",
        ],
    )
    assert m.battery.capacity == pytest.approx(36000)
    assert m.train.timesteps == 50000
    assert m.train.tensorboard is True
    assert m.validate_settings.survival_episodes == 3
    assert m.reaction_wheels[1].max_speed == pytest.approx(5000 * 2 * math.pi / 60)


def test_observation_spec_is_named(lime):
    spec = lime.observation_spec
    assert spec.names[:3] == ("sigma_BN[0]", "sigma_BN[1]", "sigma_BN[2]")
    assert spec.index("wheel_speed_fraction[2]") == spec.size - 4
    assert spec.names[-3:] == ("sun_B[0]", "sun_B[1]", "sun_B[2]")
    omega = spec.components[spec.index("omega_BN_B[0]")]
    assert omega.unit == "rad/s" and omega.scale == pytest.approx(math.radians(5.0))


def test_action_spec_carries_instructions(lime):
    spec = lime.action_spec
    assert spec.names == ("drift", "charge", "desaturate")
    assert spec.actions[0].instructions == ("task queue <- empty",)
    assert all(a.authority == "recommend" for a in spec.actions)


def test_translator_config_resolves_units(lime):
    cols = {c.column: c for c in lime.translator_config.columns}
    assert cols["RW1_SPEED"].si_factor == pytest.approx(2 * math.pi / 60)
    assert cols["EPS_BATT_I"].si_factor == pytest.approx(1e-3)
    assert cols["GPS_POS_X"].valid_max == pytest.approx(8e6)


THIRD = """\
# A 1U written from scratch, with no defaults list: only a YAML file, no code.
name: tiny1u
spacecraft: {mass: "1.3 kg", dimensions: "[0.1, 0.1, 0.1135] m"}
solar_panels:
  - {name: all_faces, area: "0.01 m**2", efficiency: 0.29, normal_B: [0, 0, 1]}
reaction_wheels:
  - {name: a, axis_B: [0.8165, 0, 0.5774], inertia: "2e-6 kg*m**2",
     max_speed: "8000 rpm", max_torque: "0.2 mN*m"}
  - {name: b, axis_B: [-0.4082, 0.7071, 0.5774], inertia: "2e-6 kg*m**2",
     max_speed: "8000 rpm", max_torque: "0.2 mN*m"}
  - {name: c, axis_B: [-0.4082, -0.7071, 0.5774], inertia: "2e-6 kg*m**2",
     max_speed: "8000 rpm", max_torque: "0.2 mN*m"}
magnetorquers:
  - {name: x, axis_B: [1, 0, 0], max_dipole: "0.05 A*m**2"}
  - {name: y, axis_B: [0, 1, 0], max_dipole: "0.05 A*m**2"}
  - {name: z, axis_B: [0, 0, 1], max_dipole: "0.05 A*m**2"}
battery: {capacity: "5 W*h"}
loads: {base: "1.2 W"}
orbit: {epoch: "2025-01-01T00:00:00Z", semi_major_axis: "6928 km", inclination: "97.6 deg"}
actions:
  - {name: idle, kind: drift}
  - {name: sun, kind: charge}
  - {name: dump, kind: desaturate, pointing: nadir}
observation:
  features: [sigma_BN, battery_charge_fraction, wheel_speed_fraction]
telemetry:
  columns:
    q1: {quantity: dimensionless, feeds: "sigma_BN[0]"}
    q2: {quantity: dimensionless, feeds: "sigma_BN[1]"}
    q3: {quantity: dimensionless, feeds: "sigma_BN[2]"}
    wa: {quantity: angular_velocity, unit: rpm, feeds: "wheel_speed[0]"}
    wb: {quantity: angular_velocity, unit: rpm, feeds: "wheel_speed[1]"}
    wc: {quantity: angular_velocity, unit: rpm, feeds: "wheel_speed[2]"}
    soc_wh: {quantity: energy, unit: W*h, feeds: battery_charge}
"""


def test_third_cubesat_needs_only_yaml(tmp_path):
    path = tmp_path / "tiny1u.yaml"
    path.write_text(textwrap.dedent(THIRD))
    m = load_mission(path)
    assert m.name == "tiny1u"
    assert m.observation_spec.size == 3 + 1 + 3
    assert m.orbit.period_s == pytest.approx(2 * math.pi * math.sqrt(6928e3**3 / 398600.4418e9))


def test_tle_orbit(tmp_path):
    from tests.conftest import MISSIONS

    m = load_mission(MISSIONS / "sixu.yaml")
    assert m.orbit.epoch_utc.year == 2021
    # 15.489 rev/day -> a = (mu / n^2)^(1/3), about 6797 km (ISS-like)
    assert m.orbit.keplerian["a"] == pytest.approx(6797e3, rel=2e-3)
    assert m.orbit.inclination == 0.0  # unused with a TLE; the elements come from it
    assert m.orbit.keplerian["i"] == pytest.approx(math.radians(51.6443))
