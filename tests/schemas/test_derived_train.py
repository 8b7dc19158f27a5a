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
    together = {"starts.wheels_together", "starts.wheels_together_saturation"}
    assert set(derived.train_derived) == {
        "gamma", "checkpoint_every_episodes", "eval_duration", "starts.battery_charge",
        "starts.wheel_speed_fraction", "starts.max_body_rate", "warm_start",
        "warm_start.states", "warm_start.thresholds", *together,
    }
    # lime's own file derives only the corner starts, which it leaves unset
    assert set(lime.train_derived) == together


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


def test_a_quarter_of_the_starts_put_every_wheel_where_the_wheels_high_case_starts():
    lime = load_mission(MISSIONS / "lime.yaml")
    starts = lime.train.starts
    assert starts.wheels_together == 0.25
    assert (starts.wheels_together_saturation.low, starts.wheels_together_saturation.high) == (
        0.85, 0.9)
    lines = derived_lines(lime)
    assert ("  train.starts.wheels_together 0.25 (derived: 0.25 of the starts with every wheel "
            "at one saturation") in "\n".join(lines)
    assert ("  train.starts.wheels_together_saturation 0.85 .. 0.9 (derived: 85-90 %: from "
            "where the wheels-high case starts") in "\n".join(lines)
    # the learner's episodes fly them; the held-out evaluation keeps the mission's own starts
    from pipeline.training.starts import training_mission

    initial = training_mission(lime).episode.initial
    assert initial.wheels_together == 0.25 and initial.wheels_together_saturation.high == 0.9
    assert lime.episode.initial.wheels_together == 0.0


def test_the_corner_follows_the_wheel_geometry():
    """A set whose weakest sign pattern holds little momentum starts its wheels-high case later."""
    data = compose(MISSIONS / "lime.yaml")
    axes = ([1, 0, 0], [0.8, 0.6, 0], [0, 0.6, 0.8])
    for w, axis in zip(data["reaction_wheels"], axes, strict=True):
        w["axis_B"] = axis
    data["train"] = {"seeds": [0]}
    mission = MissionConfig.model_validate(data)
    from schemas.derived_cases import wheel_bounds

    high = wheel_bounds(mission)[1]
    span = mission.train.starts.wheels_together_saturation
    assert high == 0.95 and (span.low, span.high) == (0.95, 0.95)  # capped at 95 %


def test_an_explicit_corner_overrides_the_derived_one():
    mission = load_mission(MISSIONS / "lime.yaml", [
        "train.starts.wheels_together=0.6",
        "train.starts.wheels_together_saturation={low: 0.8, high: 0.92}"])
    starts = mission.train.starts
    assert starts.wheels_together == 0.6
    assert (starts.wheels_together_saturation.low, starts.wheels_together_saturation.high) == (
        0.8, 0.92)
    assert not {"starts.wheels_together", "starts.wheels_together_saturation"} & set(
        mission.train_derived)
    assert starts.max_body_rate == pytest.approx(math.radians(6))  # lime's own, kept
    off = load_mission(MISSIONS / "lime.yaml", ["train.starts.wheels_together=0"])
    assert off.train.starts.wheels_together == 0.0
