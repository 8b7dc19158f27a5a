"""Fixtures: a real bundle built from a seeded SB3 policy for the lime mission."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest


@dataclass
class Built:
    directory: Path
    archive: Path
    model: object  # the SB3 ActorCriticPolicy
    mission: object


def build_bundle(out: Path, mission, activation: str = "tanh", authority=None, seed: int = 0):
    """Export a freshly initialised (seeded) SB3 MLP policy for ``mission`` into a bundle."""
    import gymnasium as gym
    import numpy as np
    import torch
    import torch.nn as nn
    from stable_baselines3.common.policies import ActorCriticPolicy

    from pipeline.training.export import bundle_files, export_policy, make_manifest, write_bundle
    from schemas.bundle import DownlinkConfig, ValidationSummary

    torch.manual_seed(seed)
    spec = mission.observation_spec
    policy = ActorCriticPolicy(
        gym.spaces.Box(-np.inf, np.inf, shape=(spec.size,), dtype=np.float32),
        gym.spaces.Discrete(len(mission.action_spec.actions)),
        lr_schedule=lambda _: 3e-4,
        net_arch=dict(pi=[64, 64], vf=[64, 64]),
        activation_fn=nn.Tanh if activation == "tanh" else nn.ReLU,
    )
    with torch.no_grad():  # spread the logits so that probabilities are far from uniform
        policy.action_net.weight.mul_(300.0)
    meta, arrays = export_policy(policy, spec, mission.action_spec.names)
    files = bundle_files(
        meta, arrays, spec, mission.action_spec, mission.translator_config,
        DownlinkConfig(health_every_cycles=5), authority=authority,
    )
    summary = ValidationSummary(passed=True)
    manifest = make_manifest(mission.name, files, summary, spec.size, meta.action_names)
    directory, archive = out / "bundle", out / "b.tar.zst"
    write_bundle(files, manifest, directory, archive)
    return Built(directory, archive, policy, mission)


@pytest.fixture(scope="session")
def built(tmp_path_factory, lime) -> Built:
    return build_bundle(tmp_path_factory.mktemp("bundle"), lime)
