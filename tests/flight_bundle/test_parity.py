"""The bundle's numpy policy reproduces the training (torch) policy's probabilities."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from flight_bundle import load_bundle
from tests.flight_bundle.conftest import build_bundle


def torch_probs(policy, obs: np.ndarray) -> np.ndarray:
    with torch.no_grad():
        dist = policy.get_distribution(torch.as_tensor(obs))
        return dist.distribution.probs.numpy().astype(np.float64)


@pytest.mark.parametrize("activation", ["tanh", "relu"])
def test_numpy_matches_torch_on_10000_observations(tmp_path, lime, activation):
    built = build_bundle(tmp_path, lime, activation=activation, seed=3)
    rng = np.random.default_rng(7)
    obs = rng.uniform(-1.5, 1.5, size=(10_000, lime.observation_spec.size)).astype(np.float32)
    reference = torch_probs(built.model, obs)
    assert reference.max() > 0.9  # the probabilities are not all near uniform
    for source in (built.directory, built.archive):
        bundle = load_bundle(source)
        got = bundle.policy.probs(obs)
        assert got.shape == reference.shape
        assert np.max(np.abs(got - reference)) < 1e-5
        assert np.array_equal(np.argmax(got, axis=1)[:100], np.argmax(reference, axis=1)[:100])


def test_parity_would_catch_a_wrong_activation(tmp_path, lime):
    """A relu network exported as tanh must differ: the parity test is not vacuous."""
    import json

    built = build_bundle(tmp_path, lime, activation="relu", seed=3)
    meta = json.loads((built.directory / "policy.json").read_text())
    from flight_bundle.bundle import read_files
    from flight_bundle.inference import NumpyPolicy
    from schemas.bundle import PolicyMeta

    meta["layers"][0]["activation"] = "tanh"
    files = read_files(built.directory)
    with np.load(built.directory / "policy.npz") as npz:
        arrays = {k: npz[k] for k in npz.files}
    wrong = NumpyPolicy(PolicyMeta.model_validate(meta), arrays)
    obs = np.random.default_rng(0).uniform(-1.5, 1.5, (1000, lime.observation_spec.size))
    assert files  # the bundle exists
    assert np.max(np.abs(wrong.probs(obs) - torch_probs(built.model, obs.astype(np.float32)))) > 1e-3
