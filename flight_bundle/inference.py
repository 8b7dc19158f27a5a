"""Numpy inference of the exported policy: dense layers, activations, softmax.

The arrays come from ``policy.npz`` and the layer order from ``policy.json``
(:class:`schemas.bundle.PolicyMeta`). Inference runs in float64 so that the result agrees with
the float32 training network to well within 1e-5.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from schemas.bundle import PolicyMeta
from schemas.errors import BundleError

_ACTIVATIONS = {
    "tanh": np.tanh,
    "relu": lambda x: np.maximum(x, 0.0),
    "identity": lambda x: x,
}


class NumpyPolicy:
    """An MLP policy over a discrete action set, evaluated with numpy alone.

    Args:
        meta: Layer order, activations, names and optional observation normalisation.
        arrays: The weights and biases named by ``meta``.

    Raises:
        BundleError: an array is missing, or the shapes do not chain.
    """

    def __init__(self, meta: PolicyMeta, arrays: Mapping[str, np.ndarray]):
        self.meta = meta
        self.action_names = meta.action_names
        self.observation_names = meta.observation_names
        self._layers: list[tuple[np.ndarray, np.ndarray, object]] = []
        width = len(meta.observation_names)
        for i, layer in enumerate(meta.layers):
            W = self._array(arrays, layer.weight, f"layers[{i}].weight")
            b = self._array(arrays, layer.bias, f"layers[{i}].bias")
            if W.ndim != 2 or b.shape != (W.shape[0],) or W.shape[1] != width:
                raise BundleError(
                    f"policy.json: layers[{i}]: expected weight (out, {width}) and bias (out,), "
                    f"got {W.shape} and {b.shape}; the exported arrays do not chain"
                )
            self._layers.append((W, b, _ACTIVATIONS[layer.activation]))
            width = W.shape[0]
        if width != len(meta.action_names):
            raise BundleError(
                f"policy.json: the last layer has {width} outputs but there are "
                f"{len(meta.action_names)} actions {list(meta.action_names)}"
            )
        n = len(meta.observation_names)
        self._mean = self._norm(arrays, meta.obs_mean, "obs_mean", n)
        self._std = None
        var = self._norm(arrays, meta.obs_var, "obs_var", n)
        if var is not None:
            self._std = np.sqrt(var + meta.obs_epsilon)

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
        x = np.asarray(obs, dtype=np.float64)
        if self._mean is not None:
            x = (x - self._mean) / self._std
            if self.meta.obs_clip is not None:
                x = np.clip(x, -self.meta.obs_clip, self.meta.obs_clip)
        for W, b, act in self._layers:
            x = act(x @ W.T + b)  # type: ignore[operator]
        return x

    def probs(self, obs: np.ndarray) -> np.ndarray:
        """Action probabilities (softmax of the logits), same leading shape as ``obs``."""
        z = self.logits(obs)
        z = z - z.max(axis=-1, keepdims=True)
        e = np.exp(z)
        return e / e.sum(axis=-1, keepdims=True)

    def act(self, obs: np.ndarray) -> int:
        """The most probable action's index for one observation."""
        return int(np.argmax(self.logits(obs)))
