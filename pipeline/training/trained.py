"""A trained policy as the validate and bundle stages see it: :func:`load_trained`.

A policy is saved as an SB3 ``policy.zip`` with a ``meta.json`` beside it (for a checkpoint,
``ckpt-<timesteps>.zip`` with ``ckpt-<timesteps>.json``). The meta carries what inference and
export need: the algorithm, the observation spec (names, units and the fixed scales the twin
divides raw SI values by; there is no running normaliser), the action names and their masks,
the network shape, the resolved mission, the seed, and the SB3 / torch versions. A
``rule_based`` policy is its ``meta.json`` alone (the rule's thresholds are in it).

What "probability" means per algorithm (the validate stage's plots and cases read it): an
actor's softmax (PPO, A2C, MaskablePPO), ``softmax(Q / train.dqn.temperature)`` for DQN, a
one-hot of the rule's choice for ``rule_based``, for ``recurrent_ppo`` the softmax after
``train.recurrent.steady_steps`` decisions holding the input from the zero state; masked actions
get 0 in all of them.

Observations given to :meth:`TrainedPolicy.probs` are already normalised, exactly as the twin
emits them.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from schemas.bundle import ActionMask, Masker, RuleMeta
from schemas.errors import StageError
from schemas.specs import ObservationSpec

if TYPE_CHECKING:
    from stable_baselines3 import PPO

META_FORMAT = "cubesat-rl-policy/1"


def _meta_path(policy_zip: Path) -> Path:
    if policy_zip.name == "policy.zip":
        return policy_zip.with_name("meta.json")
    return policy_zip.with_suffix(".json")


def _is_rule(policy_zip: Path) -> bool:
    try:
        return json.loads(_meta_path(policy_zip).read_text(encoding="utf-8")).get(
            "algorithm") == "rule_based"
    except (OSError, json.JSONDecodeError):
        return False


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
        if candidate.suffix == ".zip" and _meta_path(candidate).is_file() and _is_rule(candidate):
            return candidate  # a rule has no SB3 zip: its meta is the policy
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
    """A loaded policy with the specs it was trained on.

    Attributes:
        model: The stable-baselines3 / sb3-contrib model (None for ``rule_based``).
        obs_spec: The observation spec (order, units, scales).
        action_names: Action ``i`` of the policy is ``action_names[i]``.
        meta: The whole ``meta.json``.
        path: The policy zip it was loaded from (for a rule, where it would be).
    """

    model: Any
    obs_spec: ObservationSpec
    action_names: tuple[str, ...]
    meta: dict[str, Any] = field(repr=False)
    path: Path

    def __post_init__(self) -> None:
        if self.algorithm == "recurrent_ppo" and self.model is not None:
            # probs is then the LSTM's torch reference: called, the steady probabilities; it
            # also runs sequences (parity), flies with the state carried (survival) and
            # re-initialises (the randomised-weights check): pipeline.training.recurrent.
            from pipeline.training.recurrent import TorchRecurrent

            masker = Masker(self.masks, self.obs_spec.names, self.action_names)
            object.__setattr__(self, "probs", TorchRecurrent(
                self.model.policy, self.steady_steps, masker.allowed if masker else None))

    @property
    def steady_steps(self) -> int:
        """``recurrent_ppo``: decisions an input is held for its probabilities (else 1)."""
        return int(self.meta.get("recurrent", {}).get("steady_steps", 1))

    @property
    def algorithm(self) -> str:
        """The ``train.algorithm`` that made it (``ppo`` for a meta from before the field)."""
        return str(self.meta.get("algorithm", "ppo"))

    @property
    def masks(self) -> tuple[ActionMask, ...]:
        return tuple(ActionMask.model_validate(m) for m in self.meta.get("masks", ()))

    @property
    def temperature(self) -> float:
        """DQN's softmax temperature (1 for the others, unused)."""
        return float(self.meta.get("temperature", 1.0))

    @property
    def rule(self) -> RuleMeta | None:
        raw = self.meta.get("rule")
        return RuleMeta.model_validate(raw) if raw is not None else None

    @property
    def rule_arrays(self) -> dict[str, np.ndarray]:
        """The arrays the rule names (float64 as written)."""
        return {k: np.asarray(v, dtype=np.float64)
                for k, v in self.meta.get("rule_arrays", {}).items()}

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

    def allowed(self, obs: np.ndarray) -> np.ndarray:
        """``[N, n_actions]`` bool: the actions the masks allow."""
        return Masker(self.masks, self.obs_spec.names, self.action_names).allowed(self._check(obs))

    def probs(self, obs: np.ndarray) -> np.ndarray:
        """Action probabilities ``[N, n_actions]`` from the training library (the reference),
        masked actions at 0 (see the module docstring for what each algorithm's mean)."""
        import torch

        obs = self._check(obs)
        allowed = self.allowed(obs)
        if self.model is None:
            from flight_bundle.rule import RulePolicy

            p = RulePolicy(self.rule, self.obs_spec.names, len(self.action_names),
                           self.rule_arrays).probs(obs)
        else:
            policy = self.model.policy
            x = torch.as_tensor(obs, device=policy.device)
            with torch.no_grad():
                if self.algorithm == "dqn":
                    q = policy.q_net(x).double() / self.temperature
                    p = torch.softmax(q, dim=-1).cpu().numpy()
                elif self.algorithm == "maskable_ppo":
                    dist = policy.get_distribution(x, action_masks=allowed)
                    return dist.distribution.probs.cpu().numpy().astype(np.float64)
                else:
                    dist = policy.get_distribution(x)
                    p = dist.distribution.probs.cpu().numpy().astype(np.float64)
        p = np.where(allowed, p, 0.0)
        total = p.sum(axis=-1, keepdims=True)
        even = allowed / allowed.sum(axis=-1, keepdims=True)
        return np.where(total > 0, p / np.where(total > 0, total, 1.0), even)

    def randomized(self, seed: int):
        """``probs`` of the same network with freshly initialised weights (every layer's
        ``reset_parameters`` under a fixed torch seed, on a copy), masks and the DQN
        temperature kept; None for a rule (it has no weights)."""
        import dataclasses
        import types

        from pipeline.training.reinit import reinitialised

        if self.model is None:
            return None
        net = reinitialised(self.model.policy, seed)
        return dataclasses.replace(self, model=types.SimpleNamespace(policy=net)).probs

    def predict(self, obs: np.ndarray, deterministic: bool = True) -> np.ndarray:
        """Action indices ``[N]`` (the most probable allowed action when deterministic, else
        sampled from :meth:`probs`)."""
        p = self.probs(obs)
        if deterministic:
            return p.argmax(axis=-1).astype(np.int64)
        rng = np.random.default_rng()
        u = rng.random((len(p), 1))
        return (np.cumsum(p, axis=-1) < u).sum(axis=-1).clip(0, p.shape[1] - 1).astype(np.int64)

    def numpy_mlp(self) -> NumpyMlp:
        """The actor's weights as a :class:`NumpyMlp` (actor-critic algorithms only)."""
        if self.algorithm not in ("ppo", "a2c", "maskable_ppo"):
            raise StageError(f"{self.path}: {self.algorithm} has no actor network")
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
        StageError: no policy there, a missing or foreign meta, or a zip the library cannot
            read, or an algorithm not built.
    """
    from pipeline.training.algorithms import algorithm

    policy_zip = _resolve(Path(path))
    meta = read_meta(policy_zip)
    obs_spec = ObservationSpec.model_validate(meta["observation_spec"])
    action_names = tuple(meta["action_names"])
    algo = algorithm(str(meta.get("algorithm", "ppo")))
    if not algo.learns:
        if meta.get("rule") is None:
            raise StageError(f"{_meta_path(policy_zip)}: a rule_based policy needs its rule")
        return TrainedPolicy(model=None, obs_spec=obs_spec, action_names=action_names, meta=meta,
                             path=policy_zip)
    try:
        model = algo.load(policy_zip)
    except Exception as exc:  # SB3 raises many kinds for a damaged zip
        raise StageError(f"{policy_zip}: cannot load the {algo.name} policy: {exc}") from exc
    n_obs = int(np.prod(model.observation_space.shape))
    if n_obs != obs_spec.size or model.action_space.n != len(action_names):
        raise StageError(
            f"{policy_zip}: the network takes {n_obs} inputs and {model.action_space.n} actions, "
            f"but meta.json says {obs_spec.size} and {len(action_names)}"
        )
    return TrainedPolicy(
        model=model, obs_spec=obs_spec, action_names=action_names, meta=meta, path=policy_zip
    )
