"""recurrent_ppo end to end on the toy env: trained, exported, parity along sequences, flown by
the onboard runtime with its state carried and reset; the warm start along sequences."""

from __future__ import annotations

import json

import numpy as np
import pytest

from flight_bundle import load_bundle
from flight_bundle.inference import NumpyPolicy
from flight_bundle.lstm import STATE_RESET_NOTE
from flight_bundle.runtime import Runtime
from pipeline.progress import NullProgress
from pipeline.runner import run_pipeline
from pipeline.stages.train import TrainStage
from pipeline.training.export import bundle_files, export_policy, make_manifest, write_bundle
from pipeline.training.recurrent import TorchRecurrent, clone_sequences, fit_recurrent_actor
from pipeline.training.trained import load_trained
from pipeline.validation.checks import randomized_probs
from pipeline.validation.parity import export_parity
from pipeline.validation.survival import agent_actor
from schemas.bundle import DownlinkConfig, ValidationSummary
from schemas.errors import StageError
from schemas.loader import load_mission
from tests.flight_bundle.test_runtime import ListSink
from tests.flight_bundle.test_translator import good_record
from tests.pipeline.tiny import TINY_TRAIN, NoTwin
from tests.pipeline.toy_env import toy_vec_env

RECURRENT = [*TINY_TRAIN, "train.eval_episodes=2", "train.warm_start=null",
             "train.algorithm=recurrent_ppo", "train.recurrent.lstm_hidden_size=16",
             "train.recurrent.steady_steps=4"]


@pytest.fixture(scope="module")
def trained(lime_path, tmp_path_factory):
    mission = load_mission(lime_path, [*RECURRENT, "train.timesteps=256"])
    out = tmp_path_factory.mktemp("recurrent")
    run_pipeline(mission, out, stages=[NoTwin(), TrainStage(env_factory=toy_vec_env)],
                 progress=NullProgress())
    return mission, load_trained(out / "train"), out


@pytest.fixture(scope="module")
def exported(trained):
    mission, policy, out = trained
    meta, arrays = export_policy(policy, policy.obs_spec, policy.action_names)
    return meta, arrays


def states(spec, n=160, seed=0):
    """Observations like the twin's: components of order one."""
    return np.random.default_rng(seed).uniform(-1.0, 1.0, (n, spec.size)).astype(np.float32)


def test_the_train_stage_writes_a_recurrent_policy(trained):
    mission, policy, out = trained
    assert policy.algorithm == "recurrent_ppo" and policy.steady_steps == 4
    assert "4 decisions holding the input" in policy.meta["probability"]
    assert type(policy.model).__name__ == "RecurrentPPO"
    p = policy.probs(states(policy.obs_spec, 5))
    assert p.shape == (5, 3) and np.allclose(p.sum(axis=1), 1.0)
    evals = (out / "train" / "evaluation.csv").read_text()
    assert "ckpt-000000256" in evals


def test_export_has_parity_along_sequences_and_at_steady_inputs(trained, exported):
    _, policy, _ = trained
    meta, arrays = exported
    assert meta.kind == "recurrent" and meta.recurrent.hidden_size == 16
    assert meta.recurrent.steady_steps == 4
    numpy_policy = NumpyPolicy(meta, arrays)
    obs = states(policy.obs_spec)
    result = export_parity(policy.probs, policy.obs_spec.names, policy.action_names,
                           numpy_policy, obs, 1e-5)
    assert result["passed"] and result["max_abs_difference"] < 1e-5
    assert result["sequences"]["sequences"] == 10 and result["sequences"]["passed"]
    # a recurrent weight that only matters across decisions: the sequences catch it
    bad = dict(arrays)
    bad["lstm0_W_hh"] = arrays["lstm0_W_hh"] * 1.5
    broken = export_parity(policy.probs, policy.obs_spec.names, policy.action_names,
                           NumpyPolicy(meta, bad), obs, 1e-5)
    assert not broken["passed"] and broken["sequences"]["max_abs_difference"] > 1e-5


def test_a_feedforward_export_is_not_compared_as_recurrent(trained):
    _, policy, _ = trained

    class Mlp:
        recurrent = None
        observation_names = policy.obs_spec.names
        action_names = policy.action_names
        probs = policy.probs

    with pytest.raises(StageError, match="recurrent policy compared with a feedforward one"):
        export_parity(policy.probs, policy.obs_spec.names, policy.action_names, Mlp(),
                      states(policy.obs_spec), 1e-5)


def test_validation_hooks_fly_with_the_state_and_randomise(trained, exported):
    _, policy, _ = trained
    numpy_policy = NumpyPolicy(*exported)

    class Core:
        n = 6

    act = agent_actor(policy.probs)  # survival: the recurrent actor carries the state
    seq = states(policy.obs_spec, 6 * 5, seed=3).reshape(5, 6, -1)
    index = np.arange(6)
    state = numpy_policy.zero_state(6)
    for obs in seq:
        expected, state = numpy_policy.step(obs.astype(np.float64), state)
        assert np.array_equal(act(obs, Core(), index), expected.argmax(axis=1))
    fresh = randomized_probs(policy, seed=5)
    assert isinstance(fresh, TorchRecurrent)
    obs = states(policy.obs_spec, 8)
    assert np.abs(fresh(obs) - policy.probs(obs)).max() > 1e-3


def _bundle(mission, meta, arrays, directory):
    spec = mission.observation_spec
    files = bundle_files(meta, arrays, spec, mission.action_spec, mission.translator_config,
                         DownlinkConfig(health_every_cycles=4))
    manifest = make_manifest(mission.name, files, ValidationSummary(passed=True), spec.size,
                             meta.action_names)
    write_bundle(files, manifest, directory, None)
    return load_bundle(directory)


def _record(k: int) -> dict:
    rec = good_record()
    rec["TIME_S"] = 600.0 + 60.0 * k
    return rec


def test_the_runtime_carries_the_state_and_resets_it(trained, exported, tmp_path):
    mission, _, _ = trained
    meta, arrays = exported
    bundle = _bundle(mission, meta, arrays, tmp_path / "bundle")
    runtime = Runtime(bundle, ListSink(), clock=lambda: 42.0)
    first = runtime.cycle(_record(0)).decision
    second = runtime.cycle(_record(1)).decision
    # the same telemetry, a different decision: the state carried from the first cycle
    assert first["action"] is not None and second["action"] is not None
    gap = max(abs(first["probs"][a] - second["probs"][a]) for a in first["probs"])
    assert gap > 1e-6
    assert STATE_RESET_NOTE not in first["problems"]
    broken = _record(2)
    del broken["EPS_BATT_V"]
    refused = runtime.cycle(broken).decision
    assert refused["action"] is None and STATE_RESET_NOTE in refused["problems"]
    again = runtime.cycle(broken).decision  # already zero: not reported twice
    assert STATE_RESET_NOTE not in again["problems"]
    after = runtime.cycle(_record(3)).decision
    assert after["probs"] == pytest.approx(first["probs"], abs=1e-12)  # from the zero state
    health = [e for e in runtime.sink.events if e["kind"] == "health"][-1]
    assert health["detail"]["policy_state_resets"] == 1
    # a policy swap (an accepted update) starts the new policy from the zero state
    runtime.cycle(_record(4))
    runtime.swap("policy update", policy=NumpyPolicy(meta, arrays), version="v2")
    swap = [e for e in runtime.sink.events if e["kind"] == "swap"][-1]
    assert swap["detail"]["policy_state"] == "reset"
    swapped = runtime.cycle(_record(5)).decision
    assert swapped["probs"] == pytest.approx(first["probs"], abs=1e-12)
    assert runtime.health()["policy_state_resets"] == 2  # the gap, then the swap
    # a swap that keeps the policy keeps its state
    runtime.swap("config", version="v3")
    assert "policy_state" not in runtime.sink.events[-1]["detail"]
    kept = runtime.cycle(_record(6)).decision
    assert kept["probs"] != pytest.approx(first["probs"], abs=1e-9)
    json.dumps(runtime.sink.events)


def test_clone_sequences_follow_each_env():
    n_envs, steps = 3, 8
    xs = np.array([[k, i] for k in range(steps) for i in range(n_envs)], dtype=np.float32)
    ys = np.array([10 * i + k for k in range(steps) for i in range(n_envs)])
    x, y = clone_sequences(xs, ys, n_envs, length=4)
    assert x.shape == (6, 4, 2) and y.shape == (6, 4)
    assert np.array_equal(x[0, :, 0], [0, 1, 2, 3]) and np.all(x[0, :, 1] == 0)
    assert np.array_equal(x[1, :, 0], [4, 5, 6, 7]) and np.all(x[2, :, 1] == 1)
    assert np.array_equal(y[2], [10, 11, 12, 13])
    with pytest.raises(StageError, match="a recurrent warm start needs at least 96"):
        clone_sequences(xs[:12], ys[:12], n_envs, length=32)


def test_the_warm_start_teaches_the_lstm_what_it_must_remember(lime_path):
    """Labels that depend on the previous input only: an MLP cannot learn them, an LSTM fitted
    along sequences does."""
    import gymnasium as gym
    import torch
    from sb3_contrib.common.recurrent.policies import RecurrentActorCriticPolicy

    mission = load_mission(lime_path, [
        *TINY_TRAIN, "train.algorithm=recurrent_ppo", "train.warm_start.epochs=12",
        "train.warm_start.batch_size=256", "train.warm_start.learning_rate=0.02",
    ])
    torch.set_num_threads(1)  # as the train stage runs it (train.torch_threads)
    torch.manual_seed(0)
    d = mission.observation_spec.size
    policy = RecurrentActorCriticPolicy(
        gym.spaces.Box(-np.inf, np.inf, (d,), np.float32), gym.spaces.Discrete(3),
        lr_schedule=lambda _: 3e-4, lstm_hidden_size=8, net_arch=dict(pi=[16], vf=[16]))
    rng = np.random.default_rng(0)
    steps, n = 256, 4
    x = rng.choice([-1.0, 1.0], (steps, n, d)).astype(np.float32)
    y = np.zeros((steps, n), dtype=np.int64)
    y[1:] = (x[:-1, :, 0] > 0).astype(np.int64) + 1  # the previous decision's sign
    fit = fit_recurrent_actor(policy, x.reshape(-1, d), y.reshape(-1), mission, seed=0)
    assert fit["sequence_length"] == 32
    assert fit["held_out_agreement"] > 0.9, fit
