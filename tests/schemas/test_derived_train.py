"""The train defaults: lime's recipe, its mission-dependent numbers derived from the mission."""

from __future__ import annotations

import math

import pytest

from schemas.derived_train import derived_checkpoint_every, derived_gamma, derived_lines
from schemas.loader import compose, load_mission
from schemas.mission import MissionConfig
from tests.conftest import MISSIONS


def _lime_without_train(**train) -> MissionConfig:
    data = compose(MISSIONS / "lime.yaml")
    data["train"] = {"seeds": data["train"]["seeds"], **train}
    return MissionConfig.model_validate(data)


def test_lime_with_only_its_seeds_resolves_to_its_hand_tuned_recipe():
    lime = load_mission(MISSIONS / "lime.yaml")
    derived = _lime_without_train()
    assert derived.train.model_dump() == lime.train.model_dump()
    # every mission-dependent number was derived, and lime's own file derives none
    assert set(derived.train_derived) == {
        "gamma", "checkpoint_every_episodes", "eval_duration", "starts.battery_charge",
        "starts.wheel_speed_fraction", "starts.max_body_rate", "warm_start",
        "warm_start.states", "warm_start.thresholds",
    }
    assert lime.train_derived == {}


def test_gamma_is_a_five_orbit_horizon_in_decisions():
    period = 5677.0  # lime's 500 km orbit
    assert derived_gamma(300.0, period)[0] == 0.99
    assert derived_gamma(60.0, period)[0] == 0.998
    assert derived_gamma(600.0, period)[0] == 0.98
    assert derived_gamma(30.0, 2 * period)[0] == 0.9995
    mission = _lime_without_train()
    faster = MissionConfig.model_validate(
        {**compose(MISSIONS / "lime.yaml", ['episode.decision_interval="60 s"']),
         "train": {"seeds": [0]}})
    assert (mission.train.gamma, faster.train.gamma) == (0.99, 0.998)


def test_checkpoint_cadence_follows_the_budget():
    assert derived_checkpoint_every(1_000_000, 2880)[0] == 90  # lime: 347 episodes
    assert derived_checkpoint_every(200_000, 2880)[0] == 20
    assert derived_checkpoint_every(20_000, 2880)[0] == 2
    assert derived_checkpoint_every(512, 288)[0] == 1
    assert _lime_without_train(timesteps=200_000).train.checkpoint_every_episodes == 20


def test_what_the_file_sets_is_kept_and_not_called_derived():
    mission = _lime_without_train(gamma=0.95, starts={"battery_charge": {"low": 0.3, "high": 0.6}},
                                  warm_start={"states": 4096})
    t = mission.train
    assert t.gamma == 0.95 and "gamma" not in mission.train_derived
    assert (t.starts.battery_charge.low, t.starts.battery_charge.high) == (0.3, 0.6)
    assert t.starts.wheel_speed_fraction.high == 0.9  # the unset part of starts still derived
    assert t.warm_start.states == 4096 and t.warm_start.thresholds == {"battery_critical": 0.15}
    assert "warm_start.states" not in mission.train_derived
    scratch = _lime_without_train(warm_start=None)
    assert scratch.train.warm_start is None and "warm_start" not in scratch.train_derived


def test_the_teachers_charge_level_follows_the_mission_charge_case():
    data = compose(MISSIONS / "lime.yaml")
    cases = data["validate"]["sanity_cases"]
    cases[0]["region"]["battery_charge"]["high"] = "20 %"
    data["train"] = {"seeds": [0]}
    mission = MissionConfig.model_validate(data)
    assert mission.train.warm_start.thresholds == {"battery_critical": pytest.approx(0.2)}


def test_check_prints_the_derived_settings_with_their_rules():
    twou = load_mission(MISSIONS / "twou.yaml")
    lines = derived_lines(twou)
    assert lines[0] == "train defaults derived from the mission:"
    gamma = next(line for line in lines if line.startswith("  train.gamma "))
    assert "0.99 (derived: 1 - 300 s decisions / 7.9 h horizon (5 orbits" in gamma
    assert twou.train.starts.max_body_rate == pytest.approx(math.radians(6))
    assert twou.train.eval_duration == twou.episode.duration
