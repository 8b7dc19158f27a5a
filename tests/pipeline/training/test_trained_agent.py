"""The gate lets lime's default trained agent through and blocks always-drift on the same states.

``tests/data/lime_agent/`` is the best policy of the default ``make run`` (``runs/lime/<hash>/
train/best/policy.zip`` and ``meta.json``; seed 0, checkpoint at 1,007,616 steps). When lime's
twin, observation or validate settings change enough that this fails, retrain (``make run``)
and copy the new ``best/`` files here: the failure is the point, an agent trained on another
twin must not pass unexamined.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from pipeline.stages.validate import validate_policy
from pipeline.training.trained import load_trained
from schemas.loader import load_mission
from tests.pipeline import validate_policies as vp

pytestmark = pytest.mark.slow

AGENT = Path(__file__).resolve().parents[2] / "data" / "lime_agent"


@pytest.fixture(scope="module")
def mission(lime_path):
    # 20-day survival keeps this to seconds; `make run` flies the six months.
    return load_mission(lime_path, ['validate.survival_duration="20 day"'])


def test_the_gate_lets_the_trained_lime_agent_through(mission, tmp_path):
    policy = load_trained(AGENT)
    out = validate_policy(mission, policy, tmp_path, policy_label=str(AGENT))
    assert out["gate"]["passed"], out["gate"]["reasons"]
    assert all(c["passed"] for c in out["sanity_cases"])
    assert all(m["passed"] for m in out["monotone"])
    surv = out["survival"]["native_fast"]["policies"]
    assert surv["agent"]["survival_rate"] >= surv["rule_based"]["survival_rate"]
    assert max(surv[f"always_{a}"]["survival_rate"] for a in ("drift", "charge", "desaturate")) < 0.5


def test_the_gate_blocks_always_drift_on_the_same_settings(mission, tmp_path):
    out = validate_policy(mission, vp.constant_policy(0), tmp_path, policy_label="always drift")
    assert not out["gate"]["passed"]
    assert not out["gate"]["checks"]["sanity:battery_low_sunlit_charge"]
    assert not out["gate"]["checks"]["survival:native_fast"]
