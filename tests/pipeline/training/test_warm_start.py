"""Warm start (``train.warm_start``): the teacher's labels, the cloned actor, the frozen critic
phase, and the rule-based policy's ``battery_critical``."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from pipeline.progress import NullProgress
from pipeline.runner import run_pipeline
from pipeline.stages.train import TrainStage
from pipeline.training.checkpoints import checkpoints
from pipeline.training.starts import training_mission
from pipeline.training.trained import load_trained
from pipeline.training.warm_start import actor_parameters, fit_actor, teacher_states
from schemas.errors import ConfigError
from schemas.loader import load_mission
from tests.pipeline.tiny import TINY_TRAIN, NoTwin
from twin.baselines import rule_based_policy
from twin.core import TwinCore

TINY = [*TINY_TRAIN, "train.eval_episodes=2"]


def warm(lime_path, spec: str, *extra: str):
    return load_mission(lime_path, [*TINY, f"++train.warm_start={spec}", *extra])


def test_unknown_or_out_of_range_teacher_thresholds_are_refused(lime_path):
    with pytest.raises(ConfigError, match="unknown threshold 'battery_lo'"):
        warm(lime_path, "{thresholds: {battery_lo: 0.2}}")
    with pytest.raises(ConfigError, match="threshold 'charge_until' is a fraction"):
        warm(lime_path, "{thresholds: {charge_until: 98}}")


def test_battery_critical_charges_a_sunlit_empty_battery_before_dumping_high_wheels(lime_path):
    mission = load_mission(lime_path)
    core = TwinCore(mission, 1, 86400.0)
    core.seed(0, 3)
    core.reset(np.arange(1))
    s = core.engine.state
    plant = core.plant
    s.sunlit[:] = 1.0
    s.omega_B[:] = 0.0
    s.wheel_speeds[:] = 0.35 * plant.wheel_max_speed  # level ~0.6: high, not critical
    s.charge_J[:] = 0.1 * plant.capacity_J
    kinds = [a.name for a in mission.actions]
    assert kinds[int(rule_based_policy(mission).act_batch(s, plant)[0])] == "desaturate"
    rule = rule_based_policy(mission, battery_critical=0.15)
    assert kinds[int(rule.act_batch(s, plant)[0])] == "charge"
    s.wheel_speeds[:] = 0.6 * plant.wheel_max_speed  # level ~1.04: critical, dumping wins
    assert kinds[int(rule.act_batch(s, plant)[0])] == "desaturate"
    s.wheel_speeds[:] = 0.35 * plant.wheel_max_speed
    s.charge_J[:] = 0.5 * plant.capacity_J  # not critical: the default order again
    assert kinds[int(rule.act_batch(s, plant)[0])] == "desaturate"


@pytest.mark.slow
def test_teacher_labels_are_the_rule_on_the_states_visited_and_the_clone_learns_them(lime_path):
    mission = warm(lime_path, "{states: 6000, epochs: 15, explore: 0.2}")
    xs, ys, shares = teacher_states(training_mission(mission), seed=0)
    assert xs.shape == (6000, mission.observation_spec.size) and ys.shape == (6000,)
    assert set(np.unique(ys)) <= {0, 1, 2} and abs(sum(shares.values()) - 1) < 1e-3
    assert max(shares.values()) < 0.95  # the teacher does more than one thing on these starts

    from stable_baselines3 import PPO

    from twin.vec_env import CubeSatVecEnv

    model = PPO("MlpPolicy", CubeSatVecEnv(mission, 2), device="cpu", seed=0)
    with torch.no_grad():
        before = model.policy.get_distribution(torch.as_tensor(xs)).distribution.probs
    chance = float((before.argmax(-1).numpy() == ys).mean())
    fit = fit_actor(model.policy, xs, ys, mission, seed=0)
    majority = max(shares.values())
    assert fit["held_out_agreement"] > max(chance, majority) + 0.03, (fit, chance, majority)
    assert fit["held_out_loss"] < np.log(3) - 0.2


@pytest.mark.slow
def test_warm_start_is_checkpoint_zero_and_the_actor_stays_frozen_for_the_critic_updates(
    lime_path, tmp_path
):
    spec = "{states: 4000, epochs: 2, critic_updates: 2}"
    mission = warm(lime_path, spec, "train.timesteps=768")
    stages = [NoTwin(), TrainStage()]
    run_pipeline(mission, tmp_path, stages=stages, progress=NullProgress())
    seed_dir = tmp_path / "train" / "checkpoints" / "seed-0"
    found = checkpoints(seed_dir)
    assert [t for t, _ in found] == [0, 512, 768]
    summary = json.loads((seed_dir / "warm_start.json").read_text())
    assert summary["states"] == 4000 and summary["teacher"] == "rule_based"
    zero = json.loads(found[0][1].with_suffix(".json").read_text())
    assert zero["evaluation"]["timesteps"] == 0

    from stable_baselines3 import PPO

    def actor_and_critic(path):
        policy = PPO.load(path, device="cpu").policy
        actor = torch.cat([p.detach().flatten() for p in actor_parameters(policy)])
        critic = torch.cat([p.detach().flatten() for p in policy.mlp_extractor.value_net.parameters()])
        return actor, critic

    a0, c0 = actor_and_critic(found[0][1])
    a1, c1 = actor_and_critic(found[1][1])  # after 2 updates, both with the actor frozen
    a2, _ = actor_and_critic(found[2][1])  # the third update moves the actor
    assert torch.equal(a0, a1) and not torch.equal(c0, c1)
    assert not torch.equal(a1, a2)
    assert load_trained(tmp_path / "train").obs_spec.size == mission.observation_spec.size


def test_a_share_of_the_teachers_states_are_fresh_starts_with_the_corner_in_them(lime_path):
    """``start_share`` rows are resets themselves: with every start in the corner (every wheel
    at 86-88 %), that share of the rows has every wheel there, labelled as the rule dumps."""
    mission = warm(lime_path, "{states: 2000, start_share: 0.25}",
                   "train.starts.wheels_together=1",
                   "train.starts.wheels_together_saturation={low: 0.86, high: 0.88}")
    xs, ys, _ = teacher_states(training_mission(mission), seed=0)
    assert xs.shape == (2000, mission.observation_spec.size)
    spec = mission.observation_spec
    sl = spec.feature_slice("wheel_speed_fraction")
    scale = np.array([c.scale for c in spec.components])[sl]
    wheels = np.abs(xs[:, sl] * scale)
    corner = np.all((wheels > 0.859) & (wheels < 0.881), axis=1)
    assert corner[-500:].all()  # the start rows come last
    assert corner[:1500].mean() < 0.5  # rollouts leave the corner
    desaturate = [a.name for a in mission.actions].index("desaturate")
    assert (ys[-500:] == desaturate).mean() > 0.9
    again, labels, _ = teacher_states(training_mission(mission), seed=0)
    assert np.array_equal(again, xs) and np.array_equal(labels, ys)
