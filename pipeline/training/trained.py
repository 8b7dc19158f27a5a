"""A trained policy as the validate and bundle stages see it: :func:`load_trained`.

A policy is saved as an SB3 ``policy.zip`` with a ``meta.json`` beside it (for a checkpoint,
``ckpt-<timesteps>.zip`` with ``ckpt-<timesteps>.json``). The meta carries what inference and
export need: the observation spec (names, units and the fixed scales the twin divides raw SI
values by; there is no running normaliser), the action names, the network shape, the resolved
mission, the seed, and the SB3 / torch versions.

Observations given to :meth:`TrainedPolicy.probs` are already normalised, exactly as the twin
emits them.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from schemas.errors import StageError
from schemas.specs import ObservationSpec

if TYPE_CHECKING:
    from stable_baselines3 import PPO

META_FORMAT = "cubesat-rl-policy/1"


def _meta_path(policy_zip: Path) -> Path:
    if policy_zip.name == "policy.zip":
        return policy_zip.with_name("meta.json")
    return policy_zip.with_suffix(".json")


def _resolve(path: Path) -> Path:
    """The policy zip behind a train dir, a ``best/`` dir, a checkpoint or a zip."""
    path = Path(path)
    candidates = [path]
    if path.is_dir():
        candidates = [path / "best" / "policy.zip", path / "policy.zip"]
    elif path.suffix == ".json":
        candidates = [path.with_suffix(".zip"), path.with_name("policy.zip")]
    for candidate in candidates:
        if candidate.is_file() and candidate.suffix == ".zip":
            return candidate
    tried = ", ".join(str(c) for c in candidates)
    raise StageError(
        f"{path}: no trained policy found (looked for {tried}); "
        "hint: pass a train stage output dir, its best/ dir, or a checkpoint .zip"
    )


@dataclass(frozen=True)
class NumpyMlp:
    """The actor of an SB3 MLP policy in numpy: hidden layers, then action logits.

    Attributes:
        hidden: ``(weight [out, in], bias [out])`` per hidden layer.
        logits: ``(weight [n_actions, last], bias [n_actions])``.
        activation: ``"tanh"`` or ``"relu"``.
    """

    hidden: tuple[tuple[np.ndarray, np.ndarray], ...]
    logits: tuple[np.ndarray, np.ndarray]
    activation: str

    def probs(self, obs: np.ndarray) -> np.ndarray:
        """Action probabilities ``[N, n_actions]`` for normalised observations ``[N, obs_dim]``."""
        x = np.asarray(obs, dtype=np.float32)
        act = np.tanh if self.activation == "tanh" else (lambda v: np.maximum(v, 0.0))
        for w, b in self.hidden:
            x = act(x @ w.T + b)
        z = x @ self.logits[0].T + self.logits[1]
        z = z - z.max(axis=-1, keepdims=True)
        e = np.exp(z)
        return e / e.sum(axis=-1, keepdims=True)


@dataclass(frozen=True)
class TrainedPolicy:
    """A loaded PPO policy with the specs it was trained on.

    Attributes:
        model: The stable-baselines3 ``PPO``.
        obs_spec: The observation spec (order, units, scales).
        action_names: Action ``i`` of the policy is ``action_names[i]``.
        meta: The whole ``meta.json``.
        path: The policy zip it was loaded from.
    """

    model: PPO
    obs_spec: ObservationSpec
    action_names: tuple[str, ...]
    meta: dict[str, Any] = field(repr=False)
    path: Path

    def _check(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs, dtype=np.float32)
        if obs.ndim == 1:
            obs = obs[None, :]
        if obs.ndim != 2 or obs.shape[1] != self.obs_spec.size:
            raise StageError(
                f"{self.path}: observation: expected shape [N, {self.obs_spec.size}] "
                f"({', '.join(self.obs_spec.names)}), got {list(obs.shape)}"
            )
        return obs

    def probs(self, obs: np.ndarray) -> np.ndarray:
        """Action probabilities ``[N, n_actions]`` from the torch policy (the reference)."""
        import torch

        obs = self._check(obs)
        policy = self.model.policy
        with torch.no_grad():
            dist = policy.get_distribution(torch.as_tensor(obs, device=policy.device))
            return dist.distribution.probs.cpu().numpy().astype(np.float64)

    def predict(self, obs: np.ndarray, deterministic: bool = True) -> np.ndarray:
        """Action indices ``[N]`` (argmax when deterministic, else sampled)."""
        action, _ = self.model.predict(self._check(obs), deterministic=deterministic)
        return np.asarray(action, dtype=np.int64).reshape(-1)

    def numpy_mlp(self) -> NumpyMlp:
        """The actor's weights as a :class:`NumpyMlp` (for fast evaluation and export)."""
        return numpy_actor(self.model)


def numpy_actor(model: PPO) -> NumpyMlp:
    """Extract the actor of an SB3 ``MlpPolicy`` (shared nothing, ``net_arch=dict(pi=..)``)."""
    import torch.nn as nn

    policy = model.policy
    hidden = []
    activation = "tanh"
    for layer in policy.mlp_extractor.policy_net:
        if isinstance(layer, nn.Linear):
            hidden.append(
                (layer.weight.detach().cpu().numpy().copy(), layer.bias.detach().cpu().numpy().copy())
            )
        elif isinstance(layer, nn.ReLU):
            activation = "relu"
    head = policy.action_net
    logits = (head.weight.detach().cpu().numpy().copy(), head.bias.detach().cpu().numpy().copy())
    return NumpyMlp(hidden=tuple(hidden), logits=logits, activation=activation)


def read_meta(policy_zip: Path) -> dict[str, Any]:
    """The ``meta.json`` beside a policy zip (raises StageError when missing or foreign)."""
    meta_path = _meta_path(policy_zip)
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise StageError(
            f"{meta_path}: missing; a policy needs its meta.json (observation spec, actions)"
        ) from exc
    except json.JSONDecodeError as exc:
        raise StageError(f"{meta_path}: not valid JSON: {exc}") from exc
    if meta.get("format") != META_FORMAT:
        raise StageError(
            f"{meta_path}: format: expected {META_FORMAT!r}, got {meta.get('format')!r}"
        )
    return meta


def load_trained(path: str | Path) -> TrainedPolicy:
    """Load a trained policy.

    Args:
        path: A train stage output dir (uses ``best/``), a ``best/`` dir, a checkpoint
            ``ckpt-<t>.zip`` or its ``.json``, or any ``policy.zip`` with ``meta.json`` beside it.

    Raises:
        StageError: no policy there, a missing or foreign meta, or a zip SB3 cannot read.
    """
    from stable_baselines3 import PPO

    policy_zip = _resolve(Path(path))
    meta = read_meta(policy_zip)
    try:
        model = PPO.load(policy_zip, device="cpu")
    except Exception as exc:  # SB3 raises many kinds for a damaged zip
        raise StageError(f"{policy_zip}: cannot load the SB3 policy: {exc}") from exc
    obs_spec = ObservationSpec.model_validate(meta["observation_spec"])
    action_names = tuple(meta["action_names"])
    n_obs = int(np.prod(model.observation_space.shape))
    if n_obs != obs_spec.size or model.action_space.n != len(action_names):
        raise StageError(
            f"{policy_zip}: the network takes {n_obs} inputs and {model.action_space.n} actions, "
            f"but meta.json says {obs_spec.size} and {len(action_names)}"
        )
    return TrainedPolicy(
        model=model, obs_spec=obs_spec, action_names=action_names, meta=meta, path=policy_zip
    )
