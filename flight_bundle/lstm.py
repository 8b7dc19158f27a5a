"""A recurrent policy in numpy: LSTM layers, then the MLP head, then a softmax over the actions.

The exported arrays are those of sb3-contrib's ``RecurrentPPO`` actor (``MlpLstmPolicy``): a
PyTorch ``nn.LSTM`` (gates in PyTorch's order: input, forget, cell, output), the actor's MLP
over the LSTM output, and the action head. The cell runs in float64 so that a whole sequence
agrees with the float32 training network to well within 1e-5.

The policy has a hidden state, ``(h, c)`` per LSTM layer, zero at the start. Three ways in:

- :meth:`RecurrentNumpyPolicy.step`: one decision, state in and state out (what the onboard
  runtime uses, carrying the state between cycles in a :class:`CarriedState`);
- :meth:`RecurrentNumpyPolicy.sequence_probs`: whole sequences from the zero state (parity);
- :meth:`RecurrentNumpyPolicy.probs`: the probabilities *at* an input, defined as those after
  ``steady_steps`` decisions holding that input from the zero state (the input-space sampling
  of the validate stage and the explanations use this; ``steady_steps = 1`` is the first
  decision after a reset).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from flight_bundle.layers import ACTIVATIONS, check_dense_chain
from schemas.bundle import LayerMeta, RecurrentMeta
from schemas.errors import BundleError

#: ``(h, c)``, each ``[n_layers, hidden]`` (one sequence) or ``[n_layers, batch, hidden]``.
State = tuple[np.ndarray, np.ndarray]

def check_recurrent_shapes(recurrent: RecurrentMeta, head: Sequence[LayerMeta],
                           n_obs: int, n_actions: int,
                           shapes: Mapping[str, tuple[int, ...]]) -> set[str]:
    """The arrays a recurrent policy needs, checked on their shapes alone; returns their keys.

    Raises:
        BundleError: an array is missing or of a shape that does not chain, named.
    """
    hidden = recurrent.hidden_size
    width = n_obs
    used: set[str] = set()
    for i, layer in enumerate(recurrent.layers):
        want = {layer.weight_ih: (4 * hidden, width), layer.weight_hh: (4 * hidden, hidden),
                layer.bias: (4 * hidden,)}
        for key, shape in want.items():
            if key not in shapes:
                raise BundleError(f"policy.npz: recurrent.layers[{i}]: no array {key!r}; has "
                                  f"{sorted(shapes)[:16]}")
            if tuple(shapes[key]) != shape:
                raise BundleError(
                    f"policy.npz: recurrent.layers[{i}]: array {key!r}: expected shape {shape} "
                    f"(LSTM of {hidden} units over {width} inputs), got {tuple(shapes[key])}"
                )
        used |= set(want)
        width = hidden
    head_used, width = check_dense_chain(
        head, width, shapes,
        f"the head does not chain from the LSTM's {hidden} outputs to the {n_actions} actions")
    used |= head_used
    if width != n_actions:
        raise BundleError(f"policy.json: the last layer has {width} outputs but there are "
                          f"{n_actions} actions")
    return used


class RecurrentNumpyPolicy:
    """An LSTM policy over a discrete action set, evaluated with numpy alone.

    Args:
        recurrent: The LSTM layers' array keys, the hidden size and ``steady_steps``.
        head: The MLP over the LSTM output, then the action-logit layer.
        observation_names: Inputs, in the order the LSTM expects.
        action_names: Outputs, in the order of the logits.
        arrays: The arrays named by ``recurrent`` and ``head``.

    Raises:
        BundleError: an array is missing, non-finite, or the shapes do not chain.
    """

    def __init__(self, recurrent: RecurrentMeta, head: Sequence[LayerMeta],
                 observation_names: tuple[str, ...], action_names: tuple[str, ...],
                 arrays: Mapping[str, np.ndarray]):
        self.recurrent = recurrent
        self.observation_names = tuple(observation_names)
        self.action_names = tuple(action_names)
        check_recurrent_shapes(recurrent, head, len(self.observation_names),
                               len(self.action_names), {k: np.shape(v) for k, v in arrays.items()})
        self.hidden_size = recurrent.hidden_size
        self.steady_steps = recurrent.steady_steps
        # Per layer: input and recurrent weights transposed for x @ W and the summed bias, all
        # negated, with the cell gate's rows doubled: then one exp gives every gate, as
        # sigmoid(z) = 1 / (1 + exp(-z)) and tanh(z) = 2 * sigmoid(2 z) - 1 (exact rescalings).
        self._lstm = [
            tuple(self._gate_scaled(self._array(arrays, key), self.hidden_size)
                  for key in (layer.weight_ih, layer.weight_hh, layer.bias))
            for layer in recurrent.layers
        ]
        self._head = [
            (self._array(arrays, layer.weight).T.copy(), self._array(arrays, layer.bias),
             ACTIVATIONS[layer.activation])
            for layer in head
        ]

    @staticmethod
    def _gate_scaled(arr: np.ndarray, n: int) -> np.ndarray:
        """``-arr`` (gate rows first) transposed, the cell gate's rows (``2n:3n``) doubled."""
        out = -arr.copy()
        out[2 * n:3 * n] *= 2.0
        return out.T.copy()

    @staticmethod
    def _array(arrays: Mapping[str, np.ndarray], key: str) -> np.ndarray:
        arr = np.asarray(arrays[key], dtype=np.float64)
        if not np.all(np.isfinite(arr)):
            raise BundleError(f"policy.npz: array {key!r} holds non-finite values")
        return arr

    @property
    def observation_size(self) -> int:
        return len(self.observation_names)

    @property
    def n_layers(self) -> int:
        return len(self._lstm)

    def zero_state(self, batch: int | None = None) -> State:
        """The state at a start or after a reset: zeros, for one sequence or ``batch`` of them."""
        shape = ((self.n_layers, self.hidden_size) if batch is None
                 else (self.n_layers, batch, self.hidden_size))
        return np.zeros(shape), np.zeros(shape)

    def _cell(self, x: np.ndarray, state: State) -> tuple[np.ndarray, State]:
        """One LSTM step over every layer; ``x`` is ``[d]`` or ``[batch, d]``."""
        h_all, c_all = state
        hs, cs = [], []
        n = self.hidden_size
        for k, (w_ih, w_hh, bias) in enumerate(self._lstm):
            z = x @ w_ih
            z += h_all[k] @ w_hh
            z += bias
            np.minimum(z, 700.0, out=z)  # exp stays finite; the gate is 0 there anyway
            np.exp(z, out=z)
            z += 1.0
            s = np.reciprocal(z, out=z)  # i, f, (g + 1) / 2, o
            c = s[..., n:2 * n] * c_all[k] + s[..., :n] * (2.0 * s[..., 2 * n:3 * n] - 1.0)
            x = s[..., 3 * n:] * np.tanh(c)
            hs.append(x)
            cs.append(c)
        if len(hs) == 1:
            return x, (x[None], c[None])
        return x, (np.stack(hs), np.stack(cs))

    def _logits(self, latent: np.ndarray) -> np.ndarray:
        for w, b, act in self._head:
            latent = act(latent @ w + b)  # type: ignore[operator]
        return latent

    @staticmethod
    def _softmax(z: np.ndarray) -> np.ndarray:
        z = z - z.max(axis=-1, keepdims=True)
        e = np.exp(z)
        return e / e.sum(axis=-1, keepdims=True)

    def step(self, obs: np.ndarray, state: State) -> tuple[np.ndarray, State]:
        """One decision: probabilities for ``obs`` (``[d]`` or ``[batch, d]``) and the next state."""
        x = np.asarray(obs, dtype=np.float64)
        latent, state = self._cell(x, state)
        return self._softmax(self._logits(latent)), state

    def sequence_probs(self, obs: np.ndarray) -> np.ndarray:
        """Probabilities ``[batch, T, n_actions]`` along sequences ``[batch, T, d]`` that each
        start from the zero state."""
        seq = np.asarray(obs, dtype=np.float64)
        if seq.ndim != 3 or seq.shape[2] != self.observation_size:
            raise BundleError(f"recurrent policy: expected sequences [batch, T, "
                              f"{self.observation_size}], got {list(seq.shape)}")
        state = self.zero_state(seq.shape[0])
        out = np.empty((*seq.shape[:2], len(self.action_names)))
        for t in range(seq.shape[1]):
            out[:, t], state = self.step(seq[:, t], state)
        return out

    def probs(self, obs: np.ndarray) -> np.ndarray:
        """Probabilities at each input (``[d]`` or ``[m, d]``): after ``steady_steps`` decisions
        holding it from the zero state (see the module docstring)."""
        x = np.asarray(obs, dtype=np.float64)
        single = x.ndim == 1
        batch = x[None, :] if single else x
        state = self.zero_state(len(batch))
        for _ in range(self.steady_steps):
            p, state = self.step(batch, state)
        return p[0] if single else p

    def logits(self, obs: np.ndarray) -> np.ndarray:
        """Log-probabilities at each input (the steady definition of :meth:`probs`)."""
        return np.log(np.maximum(self.probs(obs), 1e-300))

    def act(self, obs: np.ndarray) -> int:
        """The most probable action's index at one input (steady definition)."""
        return int(np.argmax(self.probs(obs)))


#: The note a refused cycle's decision carries when it zeroed a recurrent policy's state.
STATE_RESET_NOTE = ("recurrent policy: hidden state reset to zero (no observation this cycle); "
                    "the next decision starts a new sequence")


class CarriedState:
    """A recurrent policy with the hidden state the onboard runtime carries between cycles.

    :meth:`probs` advances the state by one decision; :meth:`reset` zeroes it (after a policy
    swap, and whenever a cycle gives no observation: the LSTM must not join two pieces of
    telemetry across a gap as if they were consecutive). Everything else (names, masks) is the
    policy's.

    Args:
        policy: Anything with ``zero_state()`` and ``step(obs, state) -> (probs, state)``.
    """

    def __init__(self, policy):
        self.policy = policy
        self.action_names = policy.action_names
        self.observation_names = policy.observation_names
        self.state = policy.zero_state()
        #: Decisions since the last reset (0: the state is zero).
        self.steps = 0
        #: Resets of a non-zero state so far.
        self.resets = 0

    def __getattr__(self, name: str):
        return getattr(self.policy, name)

    def probs(self, obs: np.ndarray) -> np.ndarray:
        p, self.state = self.policy.step(obs, self.state)
        self.steps += 1
        return p

    def reset(self) -> bool:
        """Zero the state; True when it was not already zero (a reset worth reporting)."""
        if self.steps == 0:
            return False
        self.state = self.policy.zero_state()
        self.steps = 0
        self.resets += 1
        return True


def carried_state(policy) -> CarriedState | None:
    """The state carrier of a recurrent policy, None for a feedforward one."""
    return CarriedState(policy) if getattr(policy, "recurrent", None) is not None else None
