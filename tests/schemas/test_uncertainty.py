"""The ``uncertainty:`` section: distributions with units, sensor errors checked against the
telemetry columns, faults checked against the hardware, an empty section left out of dumps."""

from __future__ import annotations

import shutil

import pytest

from schemas.errors import ConfigError
from schemas.loader import load_mission
from schemas.uncertainty import UncertaintyConfig, describe, nominal, sensor_errors
from tests.conftest import MISSIONS


@pytest.fixture(scope="module")
def lime():
    return load_mission(MISSIONS / "lime.yaml")


@pytest.fixture(scope="module")
def lime_data():
    """lime composed into plain containers (validated per test with a section of its own)."""
    from schemas.loader import compose

    return compose(MISSIONS / "lime.yaml")


@pytest.fixture(scope="module")
def uncertain(tmp_path_factory):
    """lime with missions/base/uncertainty.yaml in its defaults list, as the file says."""
    root = tmp_path_factory.mktemp("missions")
    shutil.copytree(MISSIONS / "base", root / "base")
    text = (MISSIONS / "lime.yaml").read_text()
    text = text.replace("  - base/cubesat@_here_\n", "  - base/cubesat@_here_\n  - base/uncertainty@_here_\n")
    (root / "lime.yaml").write_text(text)
    return load_mission(root / "lime.yaml")


def test_an_empty_section_is_none_and_left_out_of_dumps(lime):
    assert lime.uncertainty.empty and lime.uncertainty.physics_empty
    assert "uncertainty" not in lime.model_dump(mode="json", by_alias=True)
    assert nominal(lime) is lime
    assert describe(lime) == ["uncertainty: none (every episode flies the declared spacecraft)"]


def test_the_example_file_parses_in_si(uncertain, lime):
    u = uncertain.uncertainty
    assert not u.empty
    assert u.panel_efficiency.normal == (1.0, 0.03)
    assert u.panel_degradation.uniform[1] == pytest.approx(0.03 / (365.25 * 86400), rel=1e-3)
    assert u.residual_dipole.normal == (0.0, 0.005)
    assert u.faults.wheel_stops.within == 10 * 86400.0
    noise, bias = sensor_errors(uncertain)["RW1_SPEED"]
    assert noise == pytest.approx(5 * 2 * 3.141592653589793 / 60) and bias is None
    noise, bias = sensor_errors(uncertain)["ADCS_RATE_X"]
    assert noise == pytest.approx(1.7453292519943296e-4) and bias.normal[1] == pytest.approx(8.7266e-5, rel=1e-4)
    assert nominal(uncertain) == lime
    dumped = uncertain.model_dump(mode="json", by_alias=True)["uncertainty"]
    assert dumped["inertia"] == {"normal": [1.0, 0.05]} and "uniform" not in dumped["inertia"]
    text = "\n".join(describe(uncertain))
    assert "panel_efficiency: normal(mean 1, std 0.03)" in text
    assert "sensors.EPS_BATT_V: noise std 0.01 V, bias normal(mean 0 V, std 0.02 V)" in text
    assert "faults.wheel_stops: probability 0.05 per episode, uniformly within 864000 s" in text


@pytest.mark.parametrize(("override", "expected"), [
    ('uncertainty.sensors={EPS_BAT_V: {noise: "0.01 V"}}', "did you mean 'EPS_BATT_V'?"),
    ('uncertainty.sensors={EPS_BATT_V: {noise: "0.01 A"}}', 'not a voltage'),
    ('uncertainty.sensors={EPS_BATT_V: {noise: "0.01"}}', "(no unit)"),
    ('uncertainty.sensors={EPS_BATT_DIR: {noise: 0.1}}', "a state or a clock"),
    ('uncertainty.sensors={EPS_BATT_V: {bias: {normal: {mean: "0 V", std: "-1 V"}}}}', "std must be >= 0"),
    ("uncertainty.sensors={EPS_BATT_V: {}}", "give noise, bias or both"),
    ("uncertainty.residual_dipole={normal: {mean: 0, std: 0.1}}", "expected a dipole"),
    ("uncertainty.inertia={uniform: {low: 1.2, high: 0.8}}", "low <= high"),
    ("uncertainty.inertia={gauss: {mean: 1, std: 0.1}}", "expected {normal:"),
    ("uncertainty.inertia={normal: {mean: 1}}", "expected the keys mean and std"),
    ('uncertainty.faults.wheel_stops={within: "1 day", at: "2 h"}', "exactly one of within"),
    ('uncertainty.faults.wheel_stops={at: "2 h", wheel: rw_w}', "no wheel 'rw_w'"),
    ('uncertainty.faults.rod_fails={at: "2 h", rod: mtq_q}', "no rod 'mtq_q'"),
    ('uncertainty.faults.wheel_stops={at: "2 h", probability: 1.5}', "less than or equal to 1"),
])
def test_bad_entries_are_errors_naming_the_field(lime_data, override, expected):
    import yaml
    from pydantic import ValidationError

    from schemas.loader import format_validation_error
    from schemas.mission import MissionConfig

    key, _, value = override.partition("=")
    section: dict = {}
    node = section
    parts = key.split(".")[1:]
    for part in parts[:-1]:
        node = node.setdefault(part, {})
    node[parts[-1]] = yaml.safe_load(value)
    with pytest.raises(ValidationError) as err:
        MissionConfig.model_validate({**lime_data, "uncertainty": section})
    text = str(ConfigError(format_validation_error(err.value, "lime.yaml")))
    assert expected in text and "uncertainty" in text, text


def test_a_rod_fault_needs_rods(lime_data):
    from pydantic import ValidationError

    from schemas.mission import MissionConfig

    with pytest.raises(ValidationError) as err:
        MissionConfig.model_validate({**lime_data, "magnetorquers": [],
                                      "uncertainty": {"faults": {"rod_fails": {"at": "1 h"}}}})
    assert "uncertainty.faults.rod_fails: the spacecraft has no magnetorquers" in str(err.value)


def test_distributions_sample_in_si():
    import numpy as np

    u = UncertaintyConfig.model_validate(
        {"residual_dipole": {"uniform": {"low": "-2 mA*m**2", "high": "2 mA*m**2"}},
         "inertia": {"normal": {"mean": 1.0, "std": 0.0}}})
    draws = u.residual_dipole.sample(np.random.default_rng(0), 1000)
    assert draws.min() >= -0.002 and draws.max() <= 0.002 and draws.std() > 0.001
    assert (u.inertia.sample(np.random.default_rng(0), 3) == 1.0).all()
    assert u.residual_dipole.mean == 0.0
