"""An agent of one mission flown on another mission's twin: mapped by name, or refused."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from typer.testing import CliRunner

from pipeline.cli.app import app
from pipeline.training.trained import load_trained
from pipeline.validation import report as rep
from pipeline.validation.against import map_onto
from schemas.errors import StageError
from schemas.loader import load_mission

ROOT = Path(__file__).resolve().parents[3]
AGENT = ROOT / "tests" / "data" / "lime_agent"


@pytest.fixture(scope="module")
def twou():
    return load_mission(ROOT / "missions" / "twou.yaml")


@pytest.fixture(scope="module")
def sixu():
    return load_mission(ROOT / "missions" / "sixu.yaml")


@pytest.fixture(scope="module")
def agent():
    return load_trained(AGENT)


def test_the_lime_agent_maps_onto_twou(agent, lime, twou):
    mapped = map_onto(twou, agent, trained_on="lime")
    assert mapped.mission.observation_spec.names == agent.obs_spec.names
    assert [c.scale for c in mapped.mission.observation_spec.components] == [
        c.scale for c in agent.obs_spec.components]
    assert mapped.info == {
        "trained_on": "lime", "flown_on": "twou",
        "observation_added": ["r_BN_N", "v_BN_N", "sun_B"],
        "observation_rescaled": ["omega_BN_B"],  # 5 deg/s on lime, 1 deg/s on twou
        "actions_unused": [],
    }
    assert mapped.mission.reaction_wheels == twou.reaction_wheels  # twou's spacecraft flies
    obs = np.random.default_rng(0).normal(size=(16, agent.obs_spec.size))
    np.testing.assert_allclose(mapped.policy.probs(obs), agent.probs(obs))


def test_actions_map_by_name_not_by_position(lime):
    spec = lime.observation_spec
    order = ("desaturate", "drift", "charge")

    def probs(obs):  # always its first action, "desaturate"
        out = np.zeros((len(obs), 3))
        out[:, 0] = 1.0
        return out

    pol = SimpleNamespace(obs_spec=spec, action_names=order, probs=probs)
    mapped = map_onto(lime, pol, trained_on="other")
    p = mapped.policy.probs(np.zeros((2, spec.size)))
    assert p[:, lime.action_spec.index("desaturate")].tolist() == [1.0, 1.0]
    assert mapped.policy.action_names == lime.action_spec.names


def test_lime_onto_sixu_is_refused_naming_the_fourth_wheel(agent, sixu):
    with pytest.raises(StageError) as exc:
        map_onto(sixu, agent, trained_on="lime")
    msg = str(exc.value)
    assert msg.startswith("agent trained on 'lime' flown on mission 'sixu': does not map: ")
    assert "emits ['wheel_speed_fraction[3]'] the agent never saw" in msg
    assert "has 4 reaction wheels" in msg


def test_sixu_onto_lime_is_refused_naming_the_action_and_the_wheel(sixu, lime):
    pol = SimpleNamespace(observation_spec=sixu.observation_spec, action_spec=sixu.action_spec,
                          policy=lambda obs: None)
    with pytest.raises(StageError) as exc:
        map_onto(lime, pol, trained_on="sixu")
    msg = str(exc.value)
    assert "observation ['wheel_speed_fraction[3]'] has no counterpart" in msg
    assert "action 'image' does not exist on mission 'lime'" in msg


def test_an_action_of_another_kind_is_refused(lime):
    acts = lime.action_spec
    swapped = acts.model_copy(update={"actions": (
        acts.actions[0], acts.actions[1].model_copy(update={"kind": "payload"}), acts.actions[2])})
    pol = SimpleNamespace(observation_spec=lime.observation_spec, action_spec=swapped,
                          policy=lambda obs: None)
    with pytest.raises(StageError, match="action 'charge' is a payload on the agent's mission "
                                         "but a charge on mission 'lime'"):
        map_onto(lime, pol, trained_on="x")


def test_report_says_where_the_agent_came_from():
    report = {"mission": "twou", "gate": {"passed": True, "reasons": [], "checks": {}},
              "against": {"trained_on": "lime", "flown_on": "twou",
                          "observation_added": ["sun_B"], "observation_rescaled": [],
                          "actions_unused": ["image"]}}
    md = rep.markdown(report)
    assert "An agent trained on mission `lime` flown on `twou`'s twin" in md
    assert "actions it never chooses: ['image']" in md


def test_cli_refuses_an_agent_that_does_not_map(tmp_path):
    result = CliRunner().invoke(app, ["validate", str(ROOT / "missions" / "sixu.yaml"),
                                      "--agent", str(AGENT), "--out", str(tmp_path)])
    assert result.exit_code == 2, result.output
    assert "does not map" in result.output and "wheel_speed_fraction[3]" in result.output


def test_the_mapped_agent_runs_the_whole_validate_stage(agent, twou, tmp_path):
    from pipeline.stages.validate import validate_policy
    from schemas.validate_settings import Grid, GridAxis
    from tests.pipeline import validate_policies as vp

    mapped = map_onto(twou, agent, trained_on="lime")
    small = Grid(x=GridAxis(feature="wheel_saturation", points=5),
                 y=GridAxis(feature="battery_charge", points=5))
    settings = mapped.mission.validate_settings.model_copy(update={
        "grids": (small,), "backgrounds_per_cell": 4, "survival_episodes": 2,
        "survival_duration": 7200.0})
    mission = mapped.mission.model_copy(update={"validate_": settings})
    out = validate_policy(mission, mapped.policy, tmp_path, policy_label=str(AGENT),
                          against=mapped.info,
                          backgrounds=vp.synthetic_backgrounds(mission.observation_spec))
    assert out["mission"] == "twou" and out["against"]["trained_on"] == "lime"
    surv = out["survival"]["native_fast"]["policies"]
    assert set(surv) == {"agent", "always_drift", "always_charge", "always_desaturate",
                         "rule_based"}
    assert "An agent trained on mission `lime` flown on `twou`'s twin" in (
        tmp_path / "report.md").read_text()
