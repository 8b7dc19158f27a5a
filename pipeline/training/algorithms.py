"""``train.algorithm`` -> its learner: the one dispatch point of the train stage.

:func:`algorithm` maps a name to an :class:`Algorithm`: the SB3 / sb3-contrib class, how a
fresh learner is built from ``train:``, how a checkpoint is loaded, and what the learner has
(an actor to warm start, action masks). ``rule_based`` has no learner: the train stage writes
the mission's rule as the policy (:mod:`pipeline.training.rule`).

Every learner's rollout (a PPO or A2C update, a DQN collection) covers ``n_envs * n_steps``
environment steps, so the checkpoint cadence and the per-update metrics mean the same for all.

SB3 and sb3-contrib are imported lazily, when a learner is built or loaded.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from schemas.errors import StageError
from schemas.train_settings import NOT_BUILT, TrainSettings

#: Algorithms the bundle runs as a softmax over actor logits.
ACTOR_CRITIC = ("ppo", "a2c", "maskable_ppo")


def learning_rate_schedule(rate: float, schedule: str) -> float | Callable[[float], float]:
    """SB3's learning rate: a float, or a function of the progress remaining (1 -> 0).

    SB3 computes the progress from the total timesteps of the whole run, also on resume
    (``reset_num_timesteps=False``), so a resumed run continues the same line.
    """
    if schedule == "constant":
        return rate

    def linear(progress_remaining: float) -> float:
        return rate * (0.1 + 0.9 * progress_remaining)

    return linear


def _activation(name: str):
    import torch.nn as nn

    return nn.Tanh if name == "tanh" else nn.ReLU


def _actor_critic_kwargs(t: TrainSettings) -> dict[str, Any]:
    return {
        "learning_rate": learning_rate_schedule(t.learning_rate, t.lr_schedule),
        "n_steps": t.n_steps,
        "gamma": t.gamma,
        "gae_lambda": t.gae_lambda,
        "ent_coef": t.ent_coef,
        "policy_kwargs": {
            "net_arch": {"pi": list(t.net_arch), "vf": list(t.net_arch)},
            "activation_fn": _activation(t.activation),
        },
    }


def _ppo_kwargs(t: TrainSettings) -> dict[str, Any]:
    return {
        **_actor_critic_kwargs(t),
        "batch_size": min(t.batch_size, t.n_envs * t.n_steps),
        "n_epochs": t.n_epochs,
        "clip_range": t.clip_range,
    }


def _dqn_kwargs(t: TrainSettings) -> dict[str, Any]:
    d = t.dqn
    return {
        "learning_rate": learning_rate_schedule(t.learning_rate, t.lr_schedule),
        "buffer_size": d.buffer_size,
        "learning_starts": d.learning_starts,
        "batch_size": t.batch_size,
        "gamma": t.gamma,
        # One collection = n_steps per env, as one PPO rollout.
        "train_freq": (t.n_steps, "step"),
        "gradient_steps": d.gradient_steps,
        "target_update_interval": d.target_update_interval,
        "exploration_fraction": d.exploration_fraction,
        "exploration_final_eps": d.exploration_final_eps,
        "policy_kwargs": {"net_arch": list(t.net_arch), "activation_fn": _activation(t.activation)},
    }


def _recurrent_kwargs(t: TrainSettings) -> dict[str, Any]:
    """PPO's, with the LSTM of ``train.recurrent`` (see :mod:`pipeline.training.recurrent`)."""
    kwargs = _ppo_kwargs(t)
    r = t.recurrent
    kwargs["policy_kwargs"] = {**kwargs["policy_kwargs"], "lstm_hidden_size": r.lstm_hidden_size,
                               "n_lstm_layers": r.lstm_layers, "enable_critic_lstm": True}
    return kwargs


def _sb3(name: str):
    if name == "ppo":
        from stable_baselines3 import PPO

        return PPO
    if name == "a2c":
        from stable_baselines3 import A2C

        return A2C
    if name == "dqn":
        from stable_baselines3 import DQN

        return DQN
    if name == "recurrent_ppo":
        from sb3_contrib import RecurrentPPO

        return RecurrentPPO
    from sb3_contrib import MaskablePPO

    return MaskablePPO


@dataclass(frozen=True)
class Algorithm:
    """One ``train.algorithm``.

    Attributes:
        name: The name in the mission file.
        policy_kind: How the bundle runs it (``schemas.bundle.PolicyKind``).
        has_actor: An actor-critic policy (its actor can be warm started).
        masked: Trains with action masks (the learner env must expose ``action_masks``).
        learns: False for ``rule_based`` (nothing to train).
        sb3_policy: The SB3 policy class name the learner is built with.
    """

    name: str
    policy_kind: str
    has_actor: bool
    masked: bool
    learns: bool
    _kwargs: Callable[[TrainSettings], dict[str, Any]] | None = None
    sb3_policy: str = "MlpPolicy"

    @property
    def sb3_class(self):
        """The SB3 / sb3-contrib class (imported now)."""
        if not self.learns:
            raise StageError(f"train.algorithm {self.name}: has no SB3 learner")
        return _sb3(self.name)

    def new(self, settings: TrainSettings, vec: Any, seed: int, tensorboard: str | None) -> Any:
        """A fresh learner with the mission's hyperparameters."""
        if self._kwargs is None:
            raise StageError(f"train.algorithm {self.name}: has no SB3 learner")
        return self.sb3_class(
            self.sb3_policy, vec, **self._kwargs(settings), seed=seed, device="cpu", verbose=0,
            tensorboard_log=tensorboard,
        )

    def load(self, zip_path: Path, env: Any = None, tensorboard: str | None = None) -> Any:
        """A learner saved by :meth:`new` (and ``model.save``)."""
        return self.sb3_class.load(zip_path, env=env, device="cpu", tensorboard_log=tensorboard)


ALGORITHMS: dict[str, Algorithm] = {
    "ppo": Algorithm("ppo", "actor", True, False, True, _ppo_kwargs),
    "a2c": Algorithm("a2c", "actor", True, False, True, _actor_critic_kwargs),
    "maskable_ppo": Algorithm("maskable_ppo", "actor", True, True, True, _ppo_kwargs),
    "dqn": Algorithm("dqn", "q_values", False, False, True, _dqn_kwargs),
    "rule_based": Algorithm("rule_based", "rule", False, False, False),
    "recurrent_ppo": Algorithm("recurrent_ppo", "recurrent", True, False, True,
                               _recurrent_kwargs, "MlpLstmPolicy"),
}


def algorithm(name: str) -> Algorithm:
    """The :class:`Algorithm` of ``train.algorithm`` ``name``.

    Raises:
        StageError: a name not built yet (``recurrent_ppo``), or unknown.
    """
    if name in NOT_BUILT:
        raise StageError(f"train.algorithm: {NOT_BUILT[name]}")
    try:
        return ALGORITHMS[name]
    except KeyError:
        raise StageError(
            f"train.algorithm: unknown {name!r}; expected one of {', '.join(ALGORITHMS)}"
        ) from None
