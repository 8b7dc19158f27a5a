"""Fixtures: a lime bundle that trusts a test update key, and a real outbox it wrote."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import pytest


@dataclass
class Flown:
    bundle: Path
    keys: Path
    outbox: Path
    mission: object


#: lime's default trained agent (tests/data/lime_agent/README: where it comes from).
LIME_AGENT = Path(__file__).resolve().parents[2] / "data" / "lime_agent"


def make_bundle(out: Path, mission, keys: Path, authority=None, pass_interval_s=None,
                seed: int = 5, trained: bool = False) -> Path:
    """A lime bundle with the update files of key dir ``keys`` (operator ``alice``): a seeded
    untrained SB3 policy, or (``trained``) lime's trained agent."""
    from pipeline.downlink.decode import packet_config_for
    from pipeline.signing import keygen, operator_keygen, update_files_for_bundle
    from pipeline.training.export import bundle_files, export_policy, make_manifest, write_bundle
    from schemas.bundle import DownlinkConfig, ValidationSummary

    if not (keys / "update_key.secret").exists():
        keygen(keys)
        operator_keygen(keys, "alice")
    spec = mission.observation_spec
    if trained:
        from pipeline.training.trained import load_trained

        policy = load_trained(LIME_AGENT).model.policy
    else:
        policy = _seeded_policy(mission, seed)
    meta, arrays = export_policy(policy, spec, mission.action_spec.names)
    settings = packet_config_for(mission)
    if pass_interval_s is not None:
        settings = settings.model_copy(update={"pass_interval_s": pass_interval_s})
    downlink = DownlinkConfig(health_every_cycles=50, settings=settings.model_dump(mode="json"))
    files = bundle_files(meta, arrays, spec, mission.action_spec, mission.translator_config,
                         downlink, authority=authority)
    files.update(update_files_for_bundle(key_dir=keys))
    manifest = make_manifest(mission.name, files, ValidationSummary(passed=True), spec.size,
                             meta.action_names)
    write_bundle(files, manifest, out / "bundle", None)
    return out / "bundle"


def _seeded_policy(mission, seed: int):
    import gymnasium as gym
    import numpy as np
    import torch
    import torch.nn as nn
    from stable_baselines3.common.policies import ActorCriticPolicy

    torch.manual_seed(seed)
    spec = mission.observation_spec
    policy = ActorCriticPolicy(
        gym.spaces.Box(-np.inf, np.inf, shape=(spec.size,), dtype=np.float32),
        gym.spaces.Discrete(len(mission.action_spec.actions)),
        lr_schedule=lambda _: 3e-4, net_arch=dict(pi=[64, 64], vf=[64, 64]),
        activation_fn=nn.Tanh,
    )
    with torch.no_grad():  # spread the logits so that probabilities are far from uniform
        policy.action_net.weight.mul_(300.0)
    return policy


def fly(bundle: Path, mission, outbox: Path, days: float, seed: int = 3,
        own_policy: bool = False) -> Path:
    """Serve the bundle in process on a twin rollout's telemetry file (random actions, or
    ``own_policy``: the bundle's policy flies the rollout); returns the outbox."""
    from flight_bundle import load_bundle
    from flight_bundle.serve import serve
    from pipeline.telemetry_writer import rollout, write_telemetry

    policy = load_bundle(bundle).policy if own_policy else None
    records, _ = rollout(mission, seed, days * 86400.0, policy)
    tlm = write_telemetry(outbox.parent / "telemetry.csv", mission, records)
    serve(bundle, str(tlm), outbox, install_signals=False)
    return outbox


@pytest.fixture(scope="session")
def flown(tmp_path_factory, lime) -> Flown:
    root = tmp_path_factory.mktemp("ops-flown")
    keys = root / "keys"
    bundle = make_bundle(root, lime, keys)
    outbox = fly(bundle, lime, root / "outbox", days=1.0)
    return Flown(bundle, keys, outbox, lime)
