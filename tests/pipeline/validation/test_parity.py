"""Numpy-vs-torch parity: a faithful export passes, a deliberately broken one is caught."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from pipeline.validation.parity import export_parity, reorder
from schemas.errors import StageError

torch = pytest.importorskip("torch")

NAMES = ("a", "b", "c", "d")
ACTIONS = ("drift", "charge", "desaturate")


@pytest.fixture(scope="module")
def trained():
    torch.manual_seed(0)
    net = torch.nn.Sequential(
        torch.nn.Linear(4, 16), torch.nn.Tanh(), torch.nn.Linear(16, 3)
    )
    with torch.no_grad():  # large weights, so a wrong input order matters
        net[0].weight.mul_(4.0)
        net[2].weight.mul_(4.0)

    def probs(obs):
        with torch.no_grad():
            x = torch.as_tensor(np.asarray(obs, dtype=np.float32))
            return torch.softmax(net(x), dim=-1).numpy()

    return net, probs


@dataclasses.dataclass
class Exported:
    """A numpy export in the bundle's shape: ``probs`` + the names it was exported with."""

    W1: np.ndarray
    b1: np.ndarray
    W2: np.ndarray
    b2: np.ndarray
    observation_names: tuple[str, ...] = NAMES
    action_names: tuple[str, ...] = ACTIONS

    def probs(self, obs):
        z = np.tanh(np.asarray(obs, dtype=np.float64) @ self.W1.T + self.b1) @ self.W2.T + self.b2
        e = np.exp(z - z.max(axis=1, keepdims=True))
        return e / e.sum(axis=1, keepdims=True)


def _export(net) -> Exported:
    arr = [p.detach().numpy().astype(np.float64) for p in net.parameters()]
    return Exported(*arr)


STATES = np.random.default_rng(1).normal(size=(2000, 4))


def test_a_faithful_export_agrees(trained):
    net, probs = trained
    result = export_parity(probs, NAMES, ACTIONS, _export(net), STATES, 1e-5)
    assert result["passed"] and result["max_abs_difference"] < 1e-5
    assert result["states"] == 2000 and not result["reordered"]


def test_swapped_weights_are_caught(trained):
    net, probs = trained
    broken = _export(net)
    broken.W1 = broken.W1[:, [1, 0, 2, 3]]  # columns of two inputs swapped in the export
    result = export_parity(probs, NAMES, ACTIONS, broken, STATES, 1e-5)
    assert not result["passed"]
    assert result["max_abs_difference"] > 0.05
    assert result["argmax_disagreement"] > 0.01


def test_misaligned_feature_names_are_caught(trained):
    net, probs = trained
    # The weights are right, but the bundle says its first inputs are b, a: the runtime would
    # feed them swapped, exactly as a misaligned translator does.
    misaligned = dataclasses.replace(_export(net), observation_names=("b", "a", "c", "d"))
    result = export_parity(probs, NAMES, ACTIONS, misaligned, STATES, 1e-5)
    assert result["reordered"] and not result["passed"]


def test_a_reordered_but_consistent_export_agrees(trained):
    net, probs = trained
    good = _export(net)
    perm = [2, 0, 3, 1]
    consistent = dataclasses.replace(
        good, W1=good.W1[:, perm], observation_names=tuple(NAMES[i] for i in perm)
    )
    assert export_parity(probs, NAMES, ACTIONS, consistent, STATES, 1e-5)["passed"]


def test_name_mismatches_are_errors(trained):
    net, probs = trained
    other = dataclasses.replace(_export(net), observation_names=("a", "b", "c", "e"))
    with pytest.raises(StageError, match=r"missing \['e'\], unexpected \['d'\]"):
        export_parity(probs, NAMES, ACTIONS, other, STATES, 1e-5)
    renamed = dataclasses.replace(_export(net), action_names=("drift", "desaturate", "charge"))
    with pytest.raises(StageError, match="the actions must match in order"):
        export_parity(probs, NAMES, ACTIONS, renamed, STATES, 1e-5)
    with pytest.raises(StageError, match="observation_names"):
        reorder(probs, NAMES, NAMES[:3], "bundle")


def test_the_real_export_path_is_checked(tmp_path):
    """SB3 policy -> pipeline.training.export -> flight_bundle NumpyPolicy; then a corrupted weight."""
    gym = pytest.importorskip("gymnasium")
    sb3 = pytest.importorskip("stable_baselines3")
    export = pytest.importorskip("pipeline.training.export")
    from flight_bundle.inference import NumpyPolicy
    from schemas.specs import FeatureComponent, ObservationSpec

    class Box(gym.Env):
        observation_space = gym.spaces.Box(-5, 5, (4,), np.float32)
        action_space = gym.spaces.Discrete(3)

        def reset(self, seed=None, options=None):
            return np.zeros(4, np.float32), {}

        def step(self, action):
            return np.zeros(4, np.float32), 0.0, True, False, {}

    model = sb3.PPO("MlpPolicy", Box(), n_steps=8, batch_size=8, seed=0, device="cpu")
    with torch.no_grad():  # SB3 initialises the head near zero (uniform actions): sharpen it
        model.policy.action_net.weight.mul_(100.0)
    spec = ObservationSpec(
        components=tuple(FeatureComponent(name=n, feature=n, unit="", scale=1.0) for n in NAMES)
    )
    meta, arrays = export.export_policy(model, spec, ACTIONS)

    def torch_probs(obs):
        with torch.no_grad():
            x = torch.as_tensor(np.asarray(obs, dtype=np.float32))
            return model.policy.get_distribution(x).distribution.probs.numpy()

    ok = export_parity(torch_probs, NAMES, ACTIONS, NumpyPolicy(meta, arrays), STATES, 1e-5)
    assert ok["passed"], ok
    key = meta.layers[-1].weight
    arrays = {**arrays, key: arrays[key] * -1.0}  # a sign error in the action head
    bad = export_parity(torch_probs, NAMES, ACTIONS, NumpyPolicy(meta, arrays), STATES, 1e-5)
    assert not bad["passed"] and bad["max_abs_difference"] > 0.05
