"""pipeline.training.export: unit factors re-checked with unyt at bundle time; unsupported layers refused."""

from __future__ import annotations

import pytest

from pipeline.training.export import check_translator
from schemas.errors import StageError


def test_lime_translator_passes(lime):
    check_translator(lime.translator_config, lime.observation_spec)


def test_an_altered_factor_is_caught(lime):
    cfg = lime.translator_config
    cols = list(cfg.columns)
    i = next(k for k, c in enumerate(cols) if c.column == "RW1_SPEED")
    cols[i] = cols[i].model_copy(update={"si_factor": 1.0})  # rpm treated as rad/s
    bad = cfg.model_copy(update={"columns": tuple(cols)})
    with pytest.raises(StageError, match=r"'RW1_SPEED' \(wheel_speed\[0\]\): si_factor 1.0 but "
                                         r"unyt converts 1 rpm to 0.1047"):
        check_translator(bad, lime.observation_spec)


def test_a_unit_that_does_not_measure_the_signal_is_caught(lime):
    cfg = lime.translator_config
    cols = list(cfg.columns)
    i = next(k for k, c in enumerate(cols) if c.column == "EPS_BATT_V")
    cols[i] = cols[i].model_copy(update={"unit": "mA"})
    bad = cfg.model_copy(update={"columns": tuple(cols)})
    with pytest.raises(StageError, match=r"'EPS_BATT_V' \(battery_voltage\): unit \"mA\" is not a "
                                         r"voltage"):
        check_translator(bad, lime.observation_spec)


def test_a_feature_without_telemetry_is_caught(lime):
    cfg = lime.translator_config
    cols = tuple(c for c in cfg.columns if not c.signal.startswith("wheel_speed"))
    with pytest.raises(StageError, match="wheel_speed_fraction' needs telemetry for wheel_speed"):
        check_translator(cfg.model_copy(update={"columns": cols}), lime.observation_spec)


def test_unsupported_layers_are_refused(lime):
    import gymnasium as gym
    import numpy as np
    import torch.nn as nn
    from stable_baselines3.common.policies import ActorCriticPolicy

    from pipeline.training.export import export_policy

    policy = ActorCriticPolicy(
        gym.spaces.Box(-1, 1, shape=(lime.observation_spec.size,), dtype=np.float32),
        gym.spaces.Discrete(3), lr_schedule=lambda _: 3e-4, activation_fn=nn.ELU,
    )
    with pytest.raises(StageError, match="layer ELU in the actor is not supported"):
        export_policy(policy, lime.observation_spec, lime.action_spec.names)
