"""Numpy inference of the exported policy: dense layers, activations, softmax; or the rule.

The arrays come from ``policy.npz`` and the layer order from ``policy.json``
(:class:`schemas.bundle.PolicyMeta`). Inference runs in float64 so that the result agrees with
the float32 training network to well within 1e-5.

By kind: ``actor`` probabilities are the softmax of the logits, ``q_values`` the softmax of
``Q / temperature``, ``rule`` a one-hot of :mod:`flight_bundle.rule`'s choice, ``recurrent``
the softmax after :mod:`flight_bundle.lstm`'s LSTM (a hidden state carried between decisions:
:meth:`NumpyPolicy.step`; :meth:`NumpyPolicy.probs` gives its steady probabilities). Then every
kind applies the action masks: a masked action gets probability 0 and the rest are
renormalised (should the policy give all its weight to masked actions, the allowed ones share
it equally), so a masked action is never the most probable.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from flight_bundle.layers import ACTIVATIONS, check_dense_chain
from flight_bundle.lstm import RecurrentNumpyPolicy, State, check_recurrent_shapes
from flight_bundle.rule import RulePolicy
from schemas.bundle import Masker, PolicyMeta
from schemas.errors import BundleError


def check_shapes(meta: PolicyMeta, shapes: Mapping[str, tuple[int, ...]],
                 exact: bool = True) -> None:
    """The array shapes ``meta`` needs: layers that chain from the observation to the actions.

    Runs on the shapes alone (an archive's headers, before any array is read), so a policy
    that does not fit the observation and action specs is refused before it costs memory.

    Raises:
        BundleError: an array is missing, not used, or of a shape that does not chain, named.
    """
    width = len(meta.observation_names)
    used: set[str] = set()
    if meta.kind == "rule" and meta.rule is not None:
        width = len(meta.action_names)
        used |= {meta.rule.body_inertia, meta.rule.wheel_momentum}
    if meta.recurrent is not None:
        if meta.obs_mean is not None or meta.obs_var is not None:
            raise BundleError("policy.json: a recurrent policy takes the observation as it is "
                              "(obs_mean / obs_var are not supported)")
        used = check_recurrent_shapes(meta.recurrent, meta.layers, width,
                                      len(meta.action_names), shapes)
        width = len(meta.action_names)  # checked there: the head chains from the LSTM
    else:
        mlp_used, width = check_dense_chain(
            meta.layers, width, shapes,
            f"the arrays do not chain from the {len(meta.observation_names)} observations to "
            f"the {len(meta.action_names)} actions")
        used |= mlp_used
    if width != len(meta.action_names):
        raise BundleError(
            f"policy.json: the last layer has {width} outputs but there are "
            f"{len(meta.action_names)} actions {list(meta.action_names)}"
        )
    n = len(meta.observation_names)
    for key, where in ((meta.obs_mean, "obs_mean"), (meta.obs_var, "obs_var")):
        if key is None:
            continue
        if key not in shapes:
            raise BundleError(f"policy.npz: {where}: no array {key!r}; has "
                              f"{sorted(shapes)[:16]}")
        if tuple(shapes[key]) != (n,):
            raise BundleError(f"policy.npz: {where}: expected shape ({n},), got "
                              f"{tuple(shapes[key])}")
        used.add(key)
    extra = sorted(set(shapes) - used)
    if exact and extra:
        raise BundleError(f"policy.npz: arrays {extra[:8]} are not used by policy.json; refused "
                          "(hint: export only what inference needs)")


class NumpyPolicy:
    """A policy over a discrete action set (an MLP of either kind, or the rule), numpy alone.

    Args:
        meta: Kind, layer order, activations, names, masks and optional normalisation.
        arrays: The weights and biases named by ``meta`` (none for a rule).

    Raises:
        BundleError: an array is missing, unused, non-finite, or the shapes do not chain; a
            mask or the rule reads an observation component the bundle does not have.
    """

    def __init__(self, meta: PolicyMeta, arrays: Mapping[str, np.ndarray]):
        self.meta = meta
        self.action_names = meta.action_names
        self.observation_names = meta.observation_names
        try:
            self.masker = Masker(meta.masks, meta.observation_names, meta.action_names)
            self.rule = (RulePolicy(meta.rule, meta.observation_names, len(meta.action_names),
                                    arrays) if meta.rule is not None else None)
        except ValueError as exc:
            raise BundleError(f"policy.json: {exc}") from exc
        self._scale = 1.0 / meta.temperature if meta.kind == "q_values" else 1.0
        check_shapes(meta, {k: np.shape(v) for k, v in arrays.items()}, exact=False)
        self._layers: list[tuple[np.ndarray, np.ndarray, object]] = [
            (self._array(arrays, layer.weight, f"layers[{i}].weight"),
             self._array(arrays, layer.bias, f"layers[{i}].bias"),
             ACTIVATIONS[layer.activation])
            for i, layer in enumerate(meta.layers)
        ]
        n = len(meta.observation_names)
        self._mean = self._norm(arrays, meta.obs_mean, "obs_mean", n)
        self._std = None
        var = self._norm(arrays, meta.obs_var, "obs_var", n)
        if var is not None:
            self._std = np.sqrt(var + meta.obs_epsilon)
        #: The LSTM policy of kind ``recurrent`` (None for the others).
        self.recurrent = (RecurrentNumpyPolicy(meta.recurrent, meta.layers, self.observation_names,
                                               self.action_names, arrays)
                          if meta.recurrent is not None else None)

    @staticmethod
    def _array(arrays: Mapping[str, np.ndarray], key: str, where: str) -> np.ndarray:
        if key not in arrays:
            raise BundleError(f"policy.npz: {where}: no array {key!r}; has {sorted(arrays)}")
        arr = np.asarray(arrays[key], dtype=np.float64)
        if not np.all(np.isfinite(arr)):
            raise BundleError(f"policy.npz: {where}: array {key!r} holds non-finite values")
        return arr

    def _norm(self, arrays: Mapping[str, np.ndarray], key: str | None, where: str,
              n: int) -> np.ndarray | None:
        if key is None:
            return None
        arr = self._array(arrays, key, where)
        if arr.shape != (n,):
            raise BundleError(f"policy.npz: {where}: expected shape ({n},), got {arr.shape}")
        return arr

    @property
    def observation_size(self) -> int:
        return len(self.observation_names)

    def logits(self, obs: np.ndarray) -> np.ndarray:
        """Action logits for one observation ``(n,)`` or a batch ``(m, n)``."""
        if self.recurrent is not None:
            return self.recurrent.logits(obs)
        x = np.asarray(obs, dtype=np.float64)
        if self._mean is not None:
            x = (x - self._mean) / self._std
            if self.meta.obs_clip is not None:
                x = np.clip(x, -self.meta.obs_clip, self.meta.obs_clip)
        for W, b, act in self._layers:
            x = act(x @ W.T + b)  # type: ignore[operator]
        return x

    def unmasked_probs(self, obs: np.ndarray) -> np.ndarray:
        """Action probabilities before the masks, same leading shape as ``obs``."""
        if self.rule is not None:
            return self.rule.probs(obs)
        if self.recurrent is not None:
            return self.recurrent.probs(obs)
        z = self.logits(obs) * self._scale
        z = z - z.max(axis=-1, keepdims=True)
        e = np.exp(z)
        return e / e.sum(axis=-1, keepdims=True)

    def _masked(self, p: np.ndarray, obs: np.ndarray) -> np.ndarray:
        if not self.masker:
            return p
        allowed = self.masker.allowed(obs)
        p = np.where(allowed, p, 0.0)
        total = p.sum(axis=-1, keepdims=True)
        even = allowed / allowed.sum(axis=-1, keepdims=True)
        return np.where(total > 0, p / np.where(total > 0, total, 1.0), even)

    def probs(self, obs: np.ndarray) -> np.ndarray:
        """Action probabilities, masked actions at 0; same leading shape as ``obs``."""
        return self._masked(self.unmasked_probs(obs), obs)

    # -- kind recurrent: the hidden state (the onboard runtime carries it, flight_bundle.lstm) --

    def zero_state(self, batch: int | None = None) -> State:
        """A recurrent policy's state at a start or after a reset."""
        return self._lstm().zero_state(batch)

    def step(self, obs: np.ndarray, state: State) -> tuple[np.ndarray, State]:
        """One decision of a recurrent policy: masked probabilities and the next state."""
        p, state = self._lstm().step(obs, state)
        return self._masked(p, obs), state

    def sequence_probs(self, obs: np.ndarray) -> np.ndarray:
        """A recurrent policy's masked probabilities along sequences ``[batch, T, d]``, each
        from the zero state."""
        return self._masked(self._lstm().sequence_probs(obs), np.asarray(obs))

    def _lstm(self) -> RecurrentNumpyPolicy:
        if self.recurrent is None:
            raise BundleError(f"policy of kind {self.meta.kind!r} has no hidden state")
        return self.recurrent

    def masked(self, obs: np.ndarray) -> tuple[str, ...]:
        """Names of the actions the masks exclude for one observation ``(n,)``."""
        if not self.masker:
            return ()
        allowed = self.masker.allowed(obs)
        return tuple(n for n, ok in zip(self.action_names, allowed, strict=True) if not ok)

    def act(self, obs: np.ndarray) -> int:
        """The most probable allowed action's index for one observation."""
        return int(np.argmax(self.probs(obs)))
