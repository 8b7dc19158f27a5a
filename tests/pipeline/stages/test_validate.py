"""The validate stage end to end: report, plots and the gate the bundle stage obeys."""

from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline.stages.validate import ValidateStage, summary, validate_policy
from pipeline.validation import report as rep
from schemas.errors import StageError
from schemas.validate_settings import Grid, GridAxis
from tests.pipeline import validate_policies as vp


def _quick(mission, **update):
    """The mission with a small grid and one-hour survival episodes (fast, same code paths)."""
    small = Grid(x=GridAxis(feature="wheel_saturation", points=11),
                 y=GridAxis(feature="battery_charge", points=11))
    settings = mission.validate_settings.model_copy(
        update={"grids": (small,), "backgrounds_per_cell": 16, "survival_episodes": 2,
                "survival_duration": 3600.0, **update}
    )
    return mission.model_copy(update={"validate_": settings})


@pytest.fixture(scope="module")
def quick(lime):
    return _quick(lime)


@pytest.fixture(scope="module")
def backgrounds(lime):
    return vp.synthetic_backgrounds(lime.observation_spec)


def test_gate_blocks_always_drift(quick, backgrounds, tmp_path):
    out = validate_policy(quick, vp.constant_policy(0), tmp_path, backgrounds=backgrounds)
    gate = out["gate"]
    assert gate["passed"] is False
    assert gate["checks"]["sanity:battery_low_sunlit_charge"] is False
    assert gate["checks"]["sanity:battery_full_not_charge"] is True  # drift never charges
    assert gate["checks"]["responsiveness:saturation_vs_battery"] is False
    text = "\n".join(gate["reasons"])
    assert "sanity case battery_low_sunlit_charge: the policy must choose charge" in text
    assert "responsiveness saturation_vs_battery" in text and "in 0 % of cells" in text
    assert rep.read_gate(tmp_path) == json.loads((tmp_path / "report.json").read_text())["gate"]
    assert "**Gate: FAILED**" in (tmp_path / "report.md").read_text()


def test_gate_passes_a_responsive_policy(quick, backgrounds, tmp_path):
    out = validate_policy(quick, vp.good_policy(quick.observation_spec), tmp_path,
                          backgrounds=backgrounds)
    assert out["gate"]["passed"], out["gate"]["reasons"]
    assert out["gate"]["reasons"] == []
    assert {"sanity:wheels_high_desaturate", "monotone:desaturate_rises_with_wheels",
            "survival:native_fast"} <= set(out["gate"]["checks"])
    surv = out["survival"]["native_fast"]["policies"]
    assert set(surv) == {"agent", "always_drift", "always_charge", "always_desaturate",
                         "rule_based"}
    assert out["randomized"]["skipped"].startswith("the policy has no weights")
    # every case is also scored for the rule-based policy, on the same states, ungated
    rates = [c["rule_based_pass_rate"] for c in out["sanity_cases"]]
    assert all(0.0 <= r <= 1.0 for r in rates) and len(rates) == len(quick.validate_.sanity_cases)
    md = (tmp_path / "report.md").read_text()
    assert "rule-based policy's pass rate" in md
    for kind in ("sampled", "argmax", "blend"):
        png = tmp_path / f"saturation_vs_battery_{kind}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 5000
        assert f"]({png.name})" in md
    s = summary(out)
    assert s["metrics"]["gate"] == "passed" and s["artifacts"]["report"] == "report.md"
    states = np.load(tmp_path / "backgrounds.npz")["parity_states"]
    assert states.shape == (len(backgrounds) + 11 * 11 * 16, quick.observation_spec.size)


@pytest.mark.parametrize("policy", ["battery_only", "eclipse"])
def test_gate_blocks_one_input_and_eclipse_policies(quick, backgrounds, tmp_path, policy):
    make = {"battery_only": vp.battery_only_policy, "eclipse": vp.eclipse_policy}[policy]
    out = validate_policy(quick, make(quick.observation_spec), tmp_path, backgrounds=backgrounds)
    assert not out["gate"]["passed"]
    assert any(r.startswith("monotone response") for r in out["gate"]["reasons"])


def test_gate_blocks_an_agent_that_survives_less_than_the_rule():
    def pol(rate):
        return {"survival_rate": rate, "mean_time_alive_s": 1.0, "failures": {}}

    report = {"survival": {"native": {"episodes": 10, "policies": {
        "agent": pol(0.8), "rule_based": pol(0.9)}}}}
    gate = rep.gate(report, survival_margin=0.0)
    assert not gate["passed"]
    assert gate["reasons"] == [
        "survival (native): the agent survived 80 % of 10 episodes, the rule-based policy 90 %"
    ]
    assert rep.gate(report, survival_margin=0.1)["passed"]
    assert not rep.gate({}, 0.0)["passed"]  # no checks at all is not a pass


def test_a_broken_export_fails_the_gate(quick, backgrounds, tmp_path):
    good = vp.good_policy(quick.observation_spec)
    names = quick.observation_spec.names

    class Broken:
        observation_names = names
        action_names = quick.action_spec.names

        def probs(self, obs):  # the battery and a wheel column swapped, as a bad export would
            obs = np.array(obs)
            i, j = names.index("battery_charge_fraction"), names.index("wheel_speed_fraction[0]")
            obs[:, [i, j]] = obs[:, [j, i]]
            return good(obs)

    out = validate_policy(quick, good, tmp_path, backgrounds=backgrounds, exported=Broken())
    assert out["parity"]["max_abs_difference"] > 0.1
    assert not out["gate"]["passed"] and out["gate"]["checks"]["parity"] is False
    assert any(r.startswith("export parity") for r in out["gate"]["reasons"])


def test_a_policy_for_another_observation_is_refused(quick, backgrounds, tmp_path):
    class Other:
        obs_spec = type(quick.observation_spec)(components=quick.observation_spec.components[:3])
        action_names = quick.action_spec.names

        def probs(self, obs):
            return np.full((len(obs), 3), 1 / 3)

    with pytest.raises(StageError, match="the policy was trained on observation"):
        validate_policy(quick, Other(), tmp_path, backgrounds=backgrounds)


def test_read_gate_errors(tmp_path):
    with pytest.raises(StageError, match="report.json: missing; run the validate stage first"):
        rep.read_gate(tmp_path)
    (tmp_path / "report.json").write_text('{"format": "other"}')
    with pytest.raises(StageError, match="expected a 'cubesat-rl-validation/1' report"):
        rep.read_gate(tmp_path)


def test_stage_contract(lime):
    stage = ValidateStage()
    assert stage.name == "validate" and stage.needs == ("train",)
    key = stage.config_key(lime)
    changed = lime.model_copy(update={"train": lime.train.model_copy(update={"timesteps": 7})})
    assert stage.config_key(changed) == key  # training settings arrive via the train digest


@pytest.mark.slow
def test_validate_on_the_twin_blocks_drift_and_checks_a_responsive_policy(lime, tmp_path):
    """Backgrounds from real rule-based rollouts and survival on the twin (two-day episodes)."""
    mission = _quick(lime, survival_duration=2 * 86400.0, survival_episodes=4)
    from pipeline.validation.backgrounds import collect_backgrounds

    bg = collect_backgrounds(mission, mission.validate_settings)
    assert 0.2 < float(np.mean(bg.eclipse)) < 0.5  # a 500 km orbit spends ~35 % in shadow
    drift = validate_policy(mission, vp.constant_policy(0), tmp_path / "drift", backgrounds=bg)
    assert not drift["gate"]["passed"]
    surv = drift["survival"]["native_fast"]["policies"]
    assert surv["agent"]["failures"] == {"battery_depleted": 4}
    assert surv["agent"] == surv["always_drift"]  # the same seeded episodes
    good = validate_policy(mission, vp.good_policy(mission.observation_spec),
                           tmp_path / "good", backgrounds=bg)
    # On real backgrounds the responsive policy passes every input-space check. (Survival on
    # the twin is a separate matter: an observation-only threshold rule does not match the
    # rule-based baseline, which reads the true state; the gate reports that as it should.)
    checks = {k: v for k, v in good["gate"]["checks"].items() if not k.startswith("survival")}
    assert checks and all(checks.values()), good["gate"]["reasons"]
    rule = good["survival"]["native_fast"]["policies"]["rule_based"]
    assert rule["survival_rate"] == 1.0
    assert good["gate"]["checks"]["survival:native_fast"] == (
        good["survival"]["native_fast"]["policies"]["agent"]["survival_rate"] >= 1.0
    )
