"""RecurrentPPO (sb3-contrib's ``MlpLstmPolicy``): the learner, its export, its torch reference.

The actor is an LSTM over the observation, then the MLP of ``train.net_arch``, then the action
head; the critic has an LSTM of its own (it stays on the ground). Onboard, the numpy policy
(:mod:`flight_bundle.lstm`) carries the actor's hidden state from one decision to the next.

What "the probability at an input" means for a recurrent policy: the probabilities after
``train.recurrent.steady_steps`` decisions holding that input from the zero state (the state
after a reset). The validate stage's grids, sanity cases, monotone sweeps and explanations
sample that; survival flies whole episodes with the state carried, as the bundle does; parity
compares the torch and numpy policies along whole sequences as well as at the steady inputs.

The warm start applies: the teacher's states are collected as the learner's parallel episodes
(one sequence per env), cut into :data:`CLONE_SEQUENCE`-decision pieces that each start from
the zero state, and the actor (LSTM included) is fitted to the teacher's labels along them.

Imports torch and sb3-contrib only inside functions: the train, validate and bundle stages
import this module only when the algorithm is ``recurrent_ppo``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from pipeline.training.cloning import clone_epochs
from pipeline.training.reinit import reinitialised
from schemas.bundle import LayerMeta, LstmLayerMeta, RecurrentMeta
from schemas.errors import StageError
from schemas.specs import ObservationSpec

if TYPE_CHECKING:
    import torch

    from pipeline.progress import Progress
    from schemas.mission import MissionConfig
    from twin.core import TwinCore

#: Decisions per sequence the warm start fits along (each from the zero state).
CLONE_SEQUENCE = 32
#: Decisions per sequence the parity check compares along.
PARITY_SEQUENCE = 16


# -- export ----------------------------------------------------------------------------------


def export_recurrent(
    model: Any, obs_spec: ObservationSpec, action_names: tuple[str, ...], steady_steps: int
) -> tuple[RecurrentMeta, tuple[LayerMeta, ...], dict[str, np.ndarray]]:
    """The actor of a RecurrentPPO ``MlpLstmPolicy`` as arrays.

    Returns:
        ``(RecurrentMeta, head layers, {array name: float32 array})``; the head is the
        actor's MLP over the LSTM output, then the action-logit layer.

    Raises:
        StageError: a feature extractor that is not a plain flatten, an LSTM variant the numpy
            cell does not run (no bias, batch-first, bidirectional, projected), a head layer
            other than Linear/Tanh/ReLU, or a network that does not fit the specs.
    """
    import torch.nn as nn

    policy = getattr(model, "policy", model)
    extractor = getattr(policy, "pi_features_extractor", policy.features_extractor)
    if type(extractor).__name__ != "FlattenExtractor":
        raise StageError(f"bundle: export: feature extractor {type(extractor).__name__} is not a "
                         "plain flatten; the numpy runtime runs flat observations only")
    lstm = getattr(policy, "lstm_actor", None)
    if not isinstance(lstm, nn.LSTM):
        raise StageError("bundle: export: the policy has no actor LSTM (lstm_actor); "
                         "expected sb3-contrib's RecurrentPPO MlpLstmPolicy")
    if not lstm.bias or lstm.batch_first or lstm.bidirectional or lstm.proj_size:
        raise StageError(
            "bundle: export: the actor LSTM must be unidirectional with biases, sequence-first "
            f"and unprojected (got bias={lstm.bias}, batch_first={lstm.batch_first}, "
            f"bidirectional={lstm.bidirectional}, proj_size={lstm.proj_size})"
        )
    if lstm.input_size != obs_spec.size:
        raise StageError(f"bundle: export: the LSTM takes {lstm.input_size} inputs, the "
                         f"observation spec has {obs_spec.size}")

    def f32(t: torch.Tensor) -> np.ndarray:
        return t.detach().cpu().numpy().astype(np.float32).copy()

    arrays: dict[str, np.ndarray] = {}
    lstm_layers = []
    for k in range(lstm.num_layers):
        names = (f"lstm{k}_W_ih", f"lstm{k}_W_hh", f"lstm{k}_b")
        arrays[names[0]] = f32(getattr(lstm, f"weight_ih_l{k}"))
        arrays[names[1]] = f32(getattr(lstm, f"weight_hh_l{k}"))
        # Summed in float64 then stored in float32: the numpy cell adds one bias.
        arrays[names[2]] = (getattr(lstm, f"bias_ih_l{k}").detach().double()
                            + getattr(lstm, f"bias_hh_l{k}").detach().double()
                            ).numpy().astype(np.float32)
        lstm_layers.append(LstmLayerMeta(weight_ih=names[0], weight_hh=names[1], bias=names[2]))
    linears: list[nn.Linear] = []
    activations: list[str] = []
    for module in policy.mlp_extractor.policy_net:
        if isinstance(module, nn.Linear):
            linears.append(module)
            activations.append("identity")
        elif isinstance(module, nn.Tanh | nn.ReLU) and linears and activations[-1] == "identity":
            activations[-1] = "tanh" if isinstance(module, nn.Tanh) else "relu"
        else:
            raise StageError(f"bundle: export: layer {type(module).__name__} in the actor is not "
                             "supported by the numpy runtime (Linear then Tanh or ReLU only)")
    linears.append(policy.action_net)
    activations.append("identity")
    head = []
    for i, (lin, act) in enumerate(zip(linears, activations, strict=True)):
        arrays[f"W{i}"], arrays[f"b{i}"] = f32(lin.weight), f32(lin.bias)
        head.append(LayerMeta(weight=f"W{i}", bias=f"b{i}", activation=act))
    if arrays[f"W{len(head) - 1}"].shape[0] != len(action_names):
        raise StageError(f"bundle: export: the network has {arrays[f'W{len(head) - 1}'].shape[0]} "
                         f"actions, the spec {len(action_names)}")
    meta = RecurrentMeta(layers=tuple(lstm_layers), hidden_size=lstm.hidden_size,
                         steady_steps=steady_steps)
    return meta, tuple(head), arrays


def numpy_recurrent(model: Any, obs_spec: ObservationSpec, action_names: tuple[str, ...],
                    steady_steps: int):
    """The exported numpy policy of ``model`` (for fast evaluation during training)."""
    from flight_bundle.lstm import RecurrentNumpyPolicy

    meta, head, arrays = export_recurrent(model, obs_spec, action_names, steady_steps)
    return RecurrentNumpyPolicy(meta, head, obs_spec.names, tuple(action_names), arrays)


def carried_greedy(numpy_policy: Any):
    """``act(obs [n, d]) -> actions [n]`` for the held-out evaluation: one sequence per env,
    its state carried from step to step (each env's first episode is the one scored)."""
    state: list[Any] = []

    def act(obs: np.ndarray) -> np.ndarray:
        if not state:
            state.append(numpy_policy.zero_state(len(obs)))
        probs, state[0] = numpy_policy.step(obs, state[0])
        return probs.argmax(axis=-1)

    return act


# -- the torch reference -----------------------------------------------------------------------


@dataclass
class TorchRecurrent:
    """The torch actor of a RecurrentPPO policy as the validate stage calls it.

    Calling it gives the steady probabilities at each input (see the module docstring);
    :meth:`sequences` runs whole sequences from the zero state; :meth:`actor` flies the
    survival episodes with the state carried; :meth:`randomized` is the same network with
    fresh weights.

    Attributes:
        policy: The sb3-contrib ``RecurrentActorCriticPolicy``.
        steady_steps: Decisions an input is held for its steady probabilities.
        allowed: ``allowed(obs [..., d]) -> bool [..., n_actions]``, the action masks (masked
            actions get 0, the rest renormalised, as onboard), or None.
    """

    policy: Any
    steady_steps: int
    allowed: Callable[[np.ndarray], np.ndarray] | None = None

    def _masked(self, p: np.ndarray, obs: np.ndarray) -> np.ndarray:
        if self.allowed is None:
            return p
        ok = self.allowed(obs)
        p = np.where(ok, p, 0.0)
        total = p.sum(axis=-1, keepdims=True)
        even = ok / ok.sum(axis=-1, keepdims=True)
        return np.where(total > 0, p / np.where(total > 0, total, 1.0), even)

    def _zero(self, batch: int):
        import torch

        shape = (self.policy.lstm_actor.num_layers, batch, self.policy.lstm_actor.hidden_size)
        return torch.zeros(shape), torch.zeros(shape)

    def _step(self, obs: np.ndarray, state: Any) -> tuple[np.ndarray, Any]:
        import torch

        x = torch.as_tensor(np.asarray(obs, dtype=np.float32))
        with torch.no_grad():
            dist, state = self.policy.get_distribution(x, state, torch.zeros(len(x)))
        return self._masked(dist.distribution.probs.numpy().astype(np.float64), obs), state

    def sequences(self, obs: np.ndarray) -> np.ndarray:
        """Probabilities ``[batch, T, n_actions]`` along sequences ``[batch, T, d]`` that each
        start from the zero state."""
        import torch

        seq = np.asarray(obs, dtype=np.float32)
        b, t, d = seq.shape
        # sb3-contrib's layout: the batch is sequence-major, the states are (layers, batch, H).
        x = torch.as_tensor(seq.reshape(b * t, d))
        with torch.no_grad():
            dist, _ = self.policy.get_distribution(x, self._zero(b), torch.zeros(b * t))
        p = dist.distribution.probs.numpy().astype(np.float64).reshape(b, t, -1)
        return self._masked(p, seq)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float32)
        held = np.repeat(x[:, None, :], self.steady_steps, axis=1)
        return self.sequences(held)[:, -1]

    def actor(self):
        """A survival actor (``act(obs, core, index)``): every copy of the batched twin is one
        sequence, its state carried from decision to decision, zero at the start."""
        state: list[Any] = []

        def act(obs: np.ndarray, core: TwinCore, index: np.ndarray) -> np.ndarray:
            if not state:
                state.append(self._zero(core.n))
            h, c = state[0]
            probs, (h1, c1) = self._step(obs, (h[:, index], c[:, index]))
            h[:, index], c[:, index] = h1, c1
            return np.argmax(probs, axis=1)

        return act

    def randomized(self, seed: int) -> TorchRecurrent:
        """The same network with every layer re-initialised under ``seed`` (own torch RNG)."""
        return TorchRecurrent(reinitialised(self.policy, seed), self.steady_steps, self.allowed)


def sequence_parity(reference: Any, exported: Any, states: np.ndarray, tolerance: float,
                    reference_names: Sequence[str] | None = None,
                    length: int = PARITY_SEQUENCE) -> dict[str, Any]:
    """Largest probability difference along sequences of the given states, in their order
    (``states[:m * length]`` cut into ``m`` sequences, each from the zero state).

    Args:
        reference: The torch policy's probabilities (with ``sequences``).
        exported: The numpy policy (``sequence_probs``, ``observation_names``).
        states: ``[N, d]`` in ``reference_names`` order.
        tolerance: The largest difference that passes.
        reference_names: The states' component names (default: the exported policy's); the
            exported policy gets them in its own order.
        length: Decisions per sequence.

    Raises:
        StageError: fewer states than one sequence, or a side that has no sequences.
    """
    if not callable(getattr(reference, "sequences", None)) or not callable(
            getattr(exported, "sequence_probs", None)):
        raise StageError("parity: a recurrent policy compared with a feedforward one (both "
                         "sides must run sequences)")
    states = np.asarray(states, dtype=np.float64)
    m = len(states) // length
    if m == 0:
        raise StageError(f"parity: {len(states)} states, fewer than one sequence of {length}")
    seq = states[: m * length].reshape(m, length, states.shape[1])
    names = list(exported.observation_names)
    ref_names = list(reference_names) if reference_names is not None else names
    idx = [ref_names.index(n) for n in names]
    p = reference.sequences(seq)
    q = exported.sequence_probs(seq[..., idx])
    diff = np.abs(p - q)
    return {
        "sequences": int(m),
        "length": int(length),
        "max_abs_difference": float(diff.max()),
        "max_abs_difference_last_step": float(diff[:, -1].max()),
        "argmax_disagreement": float(np.mean(p.argmax(-1) != q.argmax(-1))),
        "tolerance": tolerance,
        "passed": bool(diff.max() <= tolerance),
    }


# -- the warm start --------------------------------------------------------------------------


def clone_sequences(xs: np.ndarray, ys: np.ndarray, n_envs: int,
                    length: int = CLONE_SEQUENCE) -> tuple[np.ndarray, np.ndarray]:
    """The teacher's states (row ``k * n_envs + i`` is env ``i`` at step ``k``) as sequences
    ``[m, length, d]`` of consecutive decisions of one env, and their labels ``[m, length]``."""
    steps = len(xs) // n_envs
    usable = (steps // length) * length
    if usable == 0:
        raise StageError(f"train.warm_start.states: {len(xs)} states over {n_envs} envs give "
                         f"fewer than {length} decisions per env; a recurrent warm start needs "
                         f"at least {length * n_envs}")
    x = xs[: steps * n_envs].reshape(steps, n_envs, -1)[:usable].transpose(1, 0, 2)
    y = ys[: steps * n_envs].reshape(steps, n_envs)[:usable].T
    return (x.reshape(-1, length, x.shape[2]), y.reshape(-1, length))


def fit_recurrent_actor(policy: Any, xs: np.ndarray, ys: np.ndarray, mission: MissionConfig,
                        seed: int, progress: Progress | None = None,
                        held_out: float = 0.1) -> dict[str, float]:
    """Fit ``policy``'s actor (LSTM, MLP, head) to the teacher's labels along sequences;
    return the fit's figures (agreement of the greedy student on the ``held_out`` share of
    the sequences, losses). The counterpart of :func:`pipeline.training.warm_start.fit_actor`."""
    import torch

    ws = mission.train.warm_start
    xseq, yseq = clone_sequences(xs, ys, mission.train.n_envs)
    gen = torch.Generator().manual_seed(seed)
    order = torch.randperm(len(xseq), generator=gen)
    n_test = max(1, int(len(xseq) * held_out))
    test, train = order[:n_test], order[n_test:]
    x, y = torch.as_tensor(xseq), torch.as_tensor(yseq)
    ref = TorchRecurrent(policy, 1)
    actor = [*policy.lstm_actor.parameters(), *policy.mlp_extractor.policy_net.parameters(),
             *policy.action_net.parameters()]
    per_batch = max(1, ws.batch_size // CLONE_SEQUENCE)  # batch_size counts decisions

    def dist(idx: torch.Tensor):
        b = len(idx)
        flat = x[idx].reshape(b * CLONE_SEQUENCE, -1)
        return policy.get_distribution(flat, ref._zero(b), torch.zeros(b * CLONE_SEQUENCE))[0]

    loss_value = clone_epochs(policy, actor, train, gen, per_batch,
                              lambda idx: -dist(idx).log_prob(y[idx].reshape(-1)).mean(), ws,
                              progress)
    with torch.no_grad():
        d = dist(test)
        labels = y[test].reshape(-1)
        agree = float((d.distribution.probs.argmax(-1) == labels).float().mean())
        test_loss = float(-d.log_prob(labels).mean())
    return {"train_loss": round(loss_value, 4), "held_out_loss": round(test_loss, 4),
            "held_out_agreement": round(agree, 4),
            "held_out_states": int(n_test * CLONE_SEQUENCE),
            "sequence_length": CLONE_SEQUENCE}
