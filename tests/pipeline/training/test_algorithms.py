"""train.algorithm: each learner on the toy env end to end (train, export, bundle, parity);
action masks in training, in the reference and onboard; the rule as a policy."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from pipeline.progress import NullProgress
from pipeline.runner import run_pipeline
from pipeline.stages.train import TrainStage
from pipeline.training.algorithms import ALGORITHMS, algorithm
from pipeline.training.export import bundle_files, export_policy, make_manifest, write_bundle
from pipeline.training.trained import load_trained
from schemas.bundle import DownlinkConfig, ValidationSummary
from schemas.errors import ConfigError, StageError
from schemas.loader import load_mission
from tests.pipeline.tiny import TINY_TRAIN, NoTwin
from tests.pipeline.toy_env import toy_vec_env

TINY = [
    *TINY_TRAIN,
    "train.eval_episodes=3",
    "train.timesteps=512",
    "train.batch_size=64",
    "train.dqn.learning_starts=64",
    "train.dqn.gradient_steps=4",
    'train.eval_duration="0.25 day"',
    "train.warm_start=null",  # the toy env is not the twin the warm start's teacher flies
]
#: Charge only with the battery at 50 % or more: the toy starts at 40-90 %, so both sides occur.
CHARGE_MASK = "actions.1.requires={min_battery: 0.5}"


@pytest.fixture(scope="module")
def masked(lime_path):
    return load_mission(lime_path, [*TINY, CHARGE_MASK])


def with_train(mission, **changes):
    """``mission`` with ``train`` fields changed (cheaper than loading the file again)."""
    return mission.model_copy(update={"train": mission.train.model_copy(update=changes)})


def train(mission, out: Path, env_factory=toy_vec_env):
    stages = [NoTwin(), TrainStage(env_factory=env_factory)]
    run_pipeline(mission, out, stages=stages, progress=NullProgress())
    return load_trained(out / "train")


def bundle(mission, trained, out: Path):
    from flight_bundle.bundle import load_bundle

    spec = mission.observation_spec
    meta, arrays = export_policy(trained, spec, trained.action_names)
    files = bundle_files(meta, arrays, spec, mission.action_spec, mission.translator_config,
                         DownlinkConfig())
    manifest = make_manifest(mission.name, files, ValidationSummary(passed=True), spec.size,
                             meta.action_names)
    write_bundle(files, manifest, out / "bundle", out / "b.tar.zst")
    return load_bundle(out / "b.tar.zst")


def observations(mission, n=400, seed=0):
    """Normalised observations spread over the toy's range (battery 0..1, wheels -1..1)."""
    rng = np.random.default_rng(seed)
    spec = mission.observation_spec
    obs = rng.normal(0.0, 0.5, (n, spec.size)).astype(np.float32)
    wheels = spec.feature_slice("wheel_speed_fraction")
    obs[:, spec.index("battery_charge_fraction")] = rng.uniform(0, 1, n)
    obs[:, wheels] = rng.uniform(-1, 1, (n, wheels.stop - wheels.start))
    return obs


@pytest.mark.parametrize("algo", ["ppo", "a2c", "dqn", "maskable_ppo", "rule_based",
                                  "recurrent_ppo"])
def test_each_algorithm_trains_exports_and_flies_with_parity(masked, tmp_path, algo):
    mission = with_train(masked, algorithm=algo)
    trained = train(mission, tmp_path)
    assert trained.algorithm == algo
    loaded = bundle(mission, trained, tmp_path)
    kind = {"dqn": "q_values", "rule_based": "rule", "recurrent_ppo": "recurrent"}.get(algo, "actor")
    assert loaded.policy.meta.kind == kind
    obs = observations(mission)
    reference, onboard = trained.probs(obs), loaded.policy.probs(obs)
    assert np.abs(reference - onboard).max() < 1e-5
    np.testing.assert_allclose(onboard.sum(axis=1), 1.0, atol=1e-12)
    # The mask holds in both: no probability on charge below 50 %.
    low = obs[:, mission.observation_spec.index("battery_charge_fraction")] < 0.5
    assert low.any() and (~low).any()
    assert np.all(onboard[low, 1] == 0) and np.all(reference[low, 1] == 0)
    assert all(loaded.policy.act(o) != 1 for o in obs[low])
    # Scored on the held-out episodes like every checkpoint.
    best = json.loads((tmp_path / "train" / "best" / "meta.json").read_text())
    assert best["algorithm"] == algo and best["evaluation"]["episodes"] == 3


def test_dqn_probability_is_a_softmax_of_q_at_the_stated_temperature(masked, tmp_path):
    import torch

    mission = with_train(masked, algorithm="dqn",
                         dqn=masked.train.dqn.model_copy(update={"temperature": 0.5}))
    trained = train(mission, tmp_path)
    obs = observations(mission, 50)
    obs[:, mission.observation_spec.index("battery_charge_fraction")] = 0.7  # nothing masked
    with torch.no_grad():
        q = trained.model.policy.q_net(torch.as_tensor(obs)).double().numpy()
    z = np.exp((q - q.max(axis=1, keepdims=True)) / 0.5)
    np.testing.assert_allclose(trained.probs(obs), z / z.sum(axis=1, keepdims=True), atol=1e-9)
    assert trained.meta["probability"].startswith("softmax(Q / 0.5)")
    np.testing.assert_array_equal(trained.probs(obs).argmax(axis=1), q.argmax(axis=1))


def recording(log: list):
    """A toy vector env factory that records every (observation, action) the learner takes."""

    def factory(mission, n_envs, seed=None, duration_s=None):
        vec = toy_vec_env(mission, n_envs, seed, duration_s)
        last = {"obs": None}
        reset, step_async, step_wait = vec.reset, vec.step_async, vec.step_wait

        def on_reset():
            last["obs"] = reset()
            return last["obs"]

        def on_step_async(actions):
            log.append((np.array(last["obs"]), np.array(actions)))
            step_async(actions)

        def on_step_wait():
            out = step_wait()
            last["obs"] = out[0]
            return out

        vec.reset, vec.step_async, vec.step_wait = on_reset, on_step_async, on_step_wait
        return vec

    return factory


def test_maskable_ppo_never_takes_a_masked_action_in_training(masked, tmp_path):
    log: list = []
    mission = with_train(masked, algorithm="maskable_ppo")
    train(mission, tmp_path, env_factory=recording(log))
    i_batt = mission.observation_spec.index("battery_charge_fraction")
    obs = np.concatenate([o for o, _ in log])
    acts = np.concatenate([a for _, a in log])
    low = obs[:, i_batt] < 0.5
    assert low.sum() > 50
    assert not np.any(acts[low] == 1)


def test_plain_ppo_is_masked_onboard_and_the_decision_says_so(masked, tmp_path):
    from flight_bundle.recommend import Recommender
    from flight_bundle.translator import Translation

    mission = with_train(masked, algorithm="ppo")
    trained = train(mission, tmp_path)
    loaded = bundle(mission, trained, tmp_path)
    rec = Recommender(loaded.policy, mission.observation_spec, {}, loaded.authority)
    obs = observations(mission, 1)[0]
    obs[mission.observation_spec.index("battery_charge_fraction")] = 0.2
    d = rec.recommend(0, 0.0, Translation(time_s=0.0, observation=obs, telemetry={}, signals={},
                                             notes=())).decision
    assert d["probs"]["charge"] == 0.0 and d["action"] != "charge"
    assert "masked: charge" in d["problems"]


def test_a_precondition_the_observation_cannot_read_is_refused(lime_path):
    with pytest.raises(ConfigError, match=r"actions\[1\].requires.sunlit: needs the observation "
                                          "feature eclipse or sun_B"):
        load_mission(lime_path, ["actions.1.requires={sunlit: true}",
                                 "observation.features=[sigma_BN, omega_BN_B, "
                                 "battery_charge_fraction, wheel_speed_fraction]"])
    with pytest.raises(ConfigError, match="every action has requires"):
        load_mission(lime_path, [f"actions.{i}.requires={{min_battery: 0.1}}" for i in range(3)])


def test_every_named_algorithm_is_built(lime_path):
    assert load_mission(lime_path, ["train.algorithm=recurrent_ppo"]).train.algorithm == (
        "recurrent_ppo")
    assert algorithm("recurrent_ppo").sb3_policy == "MlpLstmPolicy"
    assert set(ALGORITHMS) == {"ppo", "a2c", "dqn", "maskable_ppo", "rule_based", "recurrent_ppo"}
    with pytest.raises(StageError, match="unknown 'sac'"):
        algorithm("sac")


def test_the_onboard_rule_decides_as_the_twins_rule(lime):
    """On the twin's own states, the numpy rule reading the observation (and given the action
    held, for the hysteresis) chooses what the twin's rule chooses from the true state."""
    from flight_bundle.rule import RulePolicy
    from twin.baselines import rule_based_policy
    from twin.core import TwinCore

    rule = rule_based_policy(lime, battery_low=0.6, wheels_high=0.3)
    onboard = RulePolicy(*rule.rule_meta(lime.observation_spec)[:1], lime.observation_spec.names, 3,
                         rule.rule_meta(lime.observation_spec)[1])
    core = TwinCore(lime, 16, 2 * 86400.0)
    for i in range(16):
        core.seed(i, i)
    obs = core.reset(np.arange(16))
    rng = np.random.default_rng(0)
    seen = set()
    for _ in range(200):
        truth = rule.act_batch(core.engine.state, core.plant)
        np.testing.assert_array_equal(onboard.choose(obs, core.engine.state.action), truth)
        seen |= set(truth.tolist())
        b = core.step(rng.integers(0, 3, 16))
        obs = b.obs
        done = b.terminated | b.truncated
        if done.any():
            obs = core.reset(np.flatnonzero(done))
    assert seen == {0, 1, 2}
