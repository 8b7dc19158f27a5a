"""The default reward derived from the mission (schemas/derived_reward.py)."""

from __future__ import annotations

from schemas.loader import compose, load_mission
from schemas.mission import MissionConfig
from tests.conftest import MISSIONS


def _terms(mission: MissionConfig) -> list[dict]:
    return [t.model_dump(exclude_none=True) for t in mission.reward.terms]


def _lime_without_reward(**changes) -> MissionConfig:
    data = compose(MISSIONS / "lime.yaml")
    del data["reward"]
    return MissionConfig.model_validate({**data, **changes})


def test_lime_without_its_reward_derives_lime_s_reward():
    lime = load_mission(MISSIONS / "lime.yaml")
    derived = _lime_without_reward()
    assert _terms(derived) == _terms(lime)
    assert derived.reward_derived and not lime.reward_derived


def test_a_written_reward_is_kept_and_twou_gets_the_derived_one():
    assert load_mission(MISSIONS / "sixu.yaml").reward_derived == []
    twou = load_mission(MISSIONS / "twou.yaml")
    kinds = [t.kind for t in twou.reward.terms]
    assert kinds == ["survival", "failure", "battery_low", "wheel_high", "mode_time", "mode_time"]
    assert len(twou.reward_derived) == len(kinds) - 1  # survival and failure share a line


def test_a_term_whose_action_the_mission_lacks_is_left_out():
    data = compose(MISSIONS / "lime.yaml")
    actions = [a for a in data["actions"] if a["kind"] != "charge"]
    trust = {**data["trust"], "actions": {k: v for k, v in data["trust"]["actions"].items()
                                          if k != "charge"}}
    m = _lime_without_reward(actions=actions, trust=trust, train={"seeds": [0], "warm_start": None})
    assert [t.action for t in m.reward.terms if t.kind == "mode_time"] == ["desaturate"]
