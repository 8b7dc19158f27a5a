"""flight_bundle.lstm: the numpy LSTM cell against torch's nn.LSTM, shapes refused by name,
the carried state and its resets."""

from __future__ import annotations

import numpy as np
import pytest

from flight_bundle.lstm import CarriedState, RecurrentNumpyPolicy, carried_state
from schemas.bundle import LayerMeta, LstmLayerMeta, RecurrentMeta
from schemas.errors import BundleError

N_OBS, HIDDEN, N_ACTIONS = 7, 12, 3
OBS = tuple(f"x{i}" for i in range(N_OBS))
ACTIONS = ("drift", "charge", "desaturate")


def torch_actor(layers: int = 2, seed: int = 0):
    """A torch LSTM, a tanh layer over it and a logit head: sb3-contrib's actor layout."""
    import torch
    import torch.nn as nn

    torch.manual_seed(seed)
    lstm = nn.LSTM(N_OBS, HIDDEN, num_layers=layers)
    hidden = nn.Linear(HIDDEN, 16)
    head = nn.Linear(16, N_ACTIONS)
    with torch.no_grad():
        head.weight.mul_(20.0)  # far from uniform, so a wrong gate shows

    def probs(seq: np.ndarray) -> np.ndarray:  # [B, T, d] from the zero state
        with torch.no_grad():
            out, _ = lstm(torch.as_tensor(seq, dtype=torch.float32).transpose(0, 1))
            z = head(torch.tanh(hidden(out))).transpose(0, 1)
            return torch.softmax(z, dim=-1).double().numpy()

    return lstm, hidden, head, probs


def export(lstm, hidden, head, steady_steps: int = 1):
    arrays, layers = {}, []
    for k in range(lstm.num_layers):
        arrays[f"ih{k}"] = getattr(lstm, f"weight_ih_l{k}").detach().numpy().copy()
        arrays[f"hh{k}"] = getattr(lstm, f"weight_hh_l{k}").detach().numpy().copy()
        arrays[f"b{k}"] = (getattr(lstm, f"bias_ih_l{k}") + getattr(lstm, f"bias_hh_l{k}")
                           ).detach().numpy().copy()
        layers.append(LstmLayerMeta(weight_ih=f"ih{k}", weight_hh=f"hh{k}", bias=f"b{k}"))
    arrays.update(W0=hidden.weight.detach().numpy().copy(), c0=hidden.bias.detach().numpy().copy(),
                  W1=head.weight.detach().numpy().copy(), c1=head.bias.detach().numpy().copy())
    head_meta = (LayerMeta(weight="W0", bias="c0", activation="tanh"),
                 LayerMeta(weight="W1", bias="c1", activation="identity"))
    meta = RecurrentMeta(layers=tuple(layers), hidden_size=HIDDEN, steady_steps=steady_steps)
    return meta, head_meta, arrays


@pytest.fixture(scope="module")
def pair():
    lstm, hidden, head, probs = torch_actor()
    meta, head_meta, arrays = export(lstm, hidden, head, steady_steps=5)
    return RecurrentNumpyPolicy(meta, head_meta, OBS, ACTIONS, arrays), probs, arrays


def test_sequences_match_torch_within_1e5(pair):
    policy, reference, _ = pair
    seq = np.random.default_rng(1).normal(0.0, 2.0, (9, 40, N_OBS))
    p, q = policy.sequence_probs(seq), reference(seq)
    assert np.abs(p - q).max() < 1e-5
    # the state matters: the same input later in a sequence is not the same decision
    held = np.repeat(seq[:, :1], 6, axis=1)
    ph = policy.sequence_probs(held)
    assert np.abs(ph[:, 0] - ph[:, -1]).max() > 1e-3


def test_steps_carry_the_state_like_the_sequence(pair):
    policy, _, _ = pair
    seq = np.random.default_rng(2).normal(size=(25, N_OBS))
    state = policy.zero_state()
    stepped = []
    for x in seq:
        p, state = policy.step(x, state)
        stepped.append(p)
    assert np.allclose(stepped, policy.sequence_probs(seq[None])[0], atol=1e-12)


def test_probs_at_an_input_are_the_steady_ones(pair):
    policy, reference, _ = pair
    obs = np.random.default_rng(3).normal(size=(11, N_OBS))
    held = np.repeat(obs[:, None], policy.steady_steps, axis=1)
    assert np.allclose(policy.probs(obs), reference(held)[:, -1], atol=1e-5)
    assert np.allclose(policy.probs(obs[0]), policy.probs(obs)[0], atol=1e-12)
    assert policy.act(obs[0]) == int(np.argmax(policy.probs(obs[0])))


def test_extreme_inputs_stay_finite(pair):
    policy, _, _ = pair
    p = policy.sequence_probs(np.full((2, 5, N_OBS), 1e6))
    assert np.all(np.isfinite(p)) and np.allclose(p.sum(-1), 1.0)


def test_a_wrong_shape_is_refused_by_name(pair):
    policy, _, arrays = pair
    meta = policy.recurrent
    head = (LayerMeta(weight="W0", bias="c0", activation="tanh"),
            LayerMeta(weight="W1", bias="c1", activation="identity"))
    bad = {**arrays, "hh1": arrays["hh1"][:, :-1]}
    with pytest.raises(BundleError, match=r"recurrent.layers\[1\]: array 'hh1': expected shape "
                                          r"\(48, 12\)"):
        RecurrentNumpyPolicy(meta, head, OBS, ACTIONS, bad)
    missing = {k: v for k, v in arrays.items() if k != "ih0"}
    with pytest.raises(BundleError, match=r"recurrent.layers\[0\]: no array 'ih0'"):
        RecurrentNumpyPolicy(meta, head, OBS, ACTIONS, missing)
    with pytest.raises(BundleError, match="does not chain from the LSTM's 12 outputs"):
        RecurrentNumpyPolicy(meta, head[1:], OBS, ACTIONS, arrays)
    with pytest.raises(BundleError, match="non-finite"):
        RecurrentNumpyPolicy(meta, head, OBS, ACTIONS, {**arrays, "b0": arrays["b0"] * np.nan})


def test_the_carried_state_advances_and_resets(pair):
    policy, _, _ = pair
    carrier = carried_state(policy)
    assert isinstance(carrier, CarriedState) and carrier.action_names == ACTIONS
    x = np.random.default_rng(4).normal(size=N_OBS)
    first = carrier.probs(x)
    second = carrier.probs(x)
    assert carrier.steps == 2 and np.abs(first - second).max() > 1e-3
    assert carrier.reset() and carrier.resets == 1
    assert not carrier.reset() and carrier.resets == 1  # already zero: not a reset to report
    assert np.allclose(carrier.probs(x), first, atol=1e-12)


def test_a_feedforward_policy_has_no_carrier():
    class Mlp:
        recurrent = None

    assert carried_state(Mlp()) is None
