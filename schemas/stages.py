"""Stage settings that every mission file may tune: twin, train, validate, bundle, downlink.

Each stage receives only its own sub-model. Defaults are sensible for a 3U CubeSat on a
2-core machine; a mission file overrides what it needs.
"""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from schemas.quantity import Q
from schemas.specs import Frozen


class TwinSettings(Frozen):
    """How the digital twin is simulated.

    Attributes:
        engine: ``native`` (fast numpy twin) or ``basilisk`` (optional extra).
        fidelity: ``fast`` (default) or ``high`` (smaller internal step).
        integrator_step: [s] Internal integration step of the attitude loop.
    """

    engine: Literal["native", "basilisk"] = "native"
    fidelity: Literal["fast", "high"] = "fast"
    integrator_step: Q("time", positive=True) = 10.0  # type: ignore[valid-type]


class TrainSettings(Frozen):
    """PPO training (stable-baselines3).

    Attributes:
        timesteps: Total environment steps per seed.
        n_envs: Batched environments in the vector env.
        n_steps: Steps per environment per update.
        batch_size: Minibatch size.
        n_epochs: Optimisation epochs per update.
        learning_rate: Adam learning rate.
        gamma: Discount factor.
        gae_lambda: GAE lambda.
        ent_coef: Entropy bonus.
        clip_range: PPO clip range.
        net_arch: Hidden layer sizes of policy and value networks.
        activation: Hidden activation.
        seeds: One training run per seed.
        episode_duration: [s] Training episodes are cut at this length (random starts).
        checkpoint_every_episodes: Checkpoint cadence, in training episodes of all envs.
        eval_episodes: Held-out seeded episodes per checkpoint evaluation.
        torch_threads: Torch intra-op threads.
        tensorboard: Also write a TensorBoard log directory.
    """

    timesteps: int = Field(default=2_000_000, gt=0)
    n_envs: int = Field(default=64, gt=0)
    n_steps: int = Field(default=256, gt=0)
    batch_size: int = Field(default=4096, gt=0)
    n_epochs: int = Field(default=5, gt=0)
    learning_rate: float = Field(default=3e-4, gt=0)
    gamma: float = Field(default=0.99, gt=0, le=1)
    gae_lambda: float = Field(default=0.95, gt=0, le=1)
    ent_coef: float = Field(default=0.01, ge=0)
    clip_range: float = Field(default=0.2, gt=0)
    net_arch: tuple[int, ...] = (64, 64)
    activation: Literal["tanh", "relu"] = "tanh"
    seeds: tuple[int, ...] = (0,)
    episode_duration: Q("time", positive=True) = 10 * 86400.0  # type: ignore[valid-type]
    checkpoint_every_episodes: int = Field(default=5, gt=0)
    eval_episodes: int = Field(default=20, gt=0)
    torch_threads: int = Field(default=1, gt=0)
    tensorboard: bool = False


class ValidateSettings(Frozen):
    """Validation by sampling the policy's input space (extended by the validate stage).

    Attributes:
        survival_episodes: Seeded full-length episodes for the survival comparison.
        engines: Twin engines to evaluate on.
    """

    survival_episodes: int = Field(default=20, gt=0)
    engines: tuple[Literal["native", "basilisk"], ...] = ("native",)


class BundleSettings(Frozen):
    """Flight bundle packaging.

    Attributes:
        archive: Also write a single-file archive of the bundle directory.
        hooks_enabled: Allow signed script-hook updates on orbit.
    """

    archive: bool = True
    hooks_enabled: bool = False


class DownlinkSettings(Frozen):
    """Downlink packets (extended by the downlink encoder).

    Attributes:
        max_packet_bytes: Largest packet written to the outbox.
        byte_budget_per_pass: Bytes the radio can send per ground pass.
    """

    max_packet_bytes: int = Field(default=1024, gt=64)
    byte_budget_per_pass: int = Field(default=200_000, gt=0)
