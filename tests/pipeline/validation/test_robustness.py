"""Survival on every engine: engine names, flights, action shares, the robustness table, the
gate's ``survival_vs_rule``."""

from __future__ import annotations

import os

import numpy as np
import pytest
from pydantic import ValidationError

from pipeline.stages.validate import validate_policy
from pipeline.validation import report as rep
from pipeline.validation import survival as sv
from schemas.loader import load_mission
from schemas.validate_settings import Grid, GridAxis, ValidateSettings
from tests.pipeline import validate_policies as vp

HOUR = 3600.0


def test_engine_names_and_the_native_alias():
    assert ValidateSettings().engines == ("native_fast",)
    assert ValidateSettings(engines=["native", "basilisk"]).engines == ("native_fast", "basilisk")
    with pytest.raises(ValidationError, match="engines listed twice: \\['native_fast'\\]"):
        ValidateSettings(engines=["native", "native_fast"])
    with pytest.raises(ValidationError, match="'native_fast', 'native_high' or 'basilisk'"):
        ValidateSettings(engines=["native_medium"])
    with pytest.raises(ValidationError, match="survival_vs_rule"):
        ValidateSettings(survival_vs_rule="some_engines")


def test_the_robustness_overrides_compose(lime_path):
    from pipeline.cli.validate import ROBUSTNESS_OVERRIDES

    m = load_mission(lime_path, [*ROBUSTNESS_OVERRIDES, 'validate.engine_survival={basilisk:'
                                 '{episodes:2,duration:"6 hour"}}'])
    v = m.validate_settings
    assert v.engines == ("native_fast", "native_high", "basilisk") and v.randomised_twin
    assert v.engine_survival["basilisk"].episodes == 2
    assert v.engine_survival["basilisk"].duration == 6 * HOUR
    assert sv.flights(m, v) == ["native_fast", "native_high", "basilisk", sv.RANDOMISED]


def test_flight_missions_set_engine_and_fidelity(lime):
    high = sv.flight_mission(lime, "native_high")
    assert (high.twin.engine, high.twin.fidelity) == ("native", "high")
    assert sv.flight_mission(lime, "basilisk").twin.engine == "basilisk"
    assert sv.flight_mission(high, "native_fast").twin.fidelity == "fast"
    assert sv.flight_mission(lime, "native_fast") is lime  # nothing to change
    settings = ValidateSettings(
        survival_episodes=7, survival_duration="3 day",
        engine_survival={"native_high": {"episodes": 2}, "basilisk": {"duration": "1 hour"}},
    )
    assert sv.flight_episodes(settings, "native_fast", 1.0) == (7, 3 * 86400.0)
    assert sv.flight_episodes(settings, "native_high", 1.0) == (2, 3 * 86400.0)
    assert sv.flight_episodes(settings, "basilisk", 1.0) == (7, HOUR)
    assert sv.flight_episodes(ValidateSettings(), "native_fast", 5.0) == (20, 5.0)


def test_fly_counts_action_shares_of_live_decisions(lime):
    n = len(lime.action_spec.names)
    actors = {"charge": sv.constant_actor(1), **sv.baseline_actors(lime)}
    res = sv.fly(lime, actors, 2, 6 * HOUR, seed=3)
    for p in res["policies"].values():
        assert len(p["action_shares"]) == n
        assert sum(p["action_shares"].values()) == pytest.approx(1.0)
    assert res["policies"]["charge"]["action_shares"]["charge"] == 1.0
    assert res["policies"]["charge"] == res["policies"]["always_charge"]  # same seeds
    rule = res["policies"]["rule_based"]["action_shares"]
    assert 0 < rule["drift"] < 1  # the rule switches modes within six hours


def test_randomised_flight_without_uncertainty_is_skipped(lime):
    res = sv.survival_comparison(lime, vp.constant_policy(0), lime.validate_settings,
                                 sv.RANDOMISED)
    assert res == {"skipped": "the mission has no uncertainty: section (nothing to randomise)"}


def _pol(rate, shares=None):
    return {"survival_rate": rate, "mean_time_alive_s": 1.0, "failures": {} if rate == 1 else
            {"wheel_speed_limit": 1}, "action_shares": shares or {"drift": 1.0}}


def _report():
    return {"survival": {
        "native_fast": {"episodes": 2, "duration_s": 86400.0, "engine": {
            "engine": "native", "fidelity": "fast", "uncertainty": False},
            "policies": {"agent": _pol(1.0), "rule_based": _pol(0.5)}},
        "native_high": {"episodes": 2, "duration_s": 86400.0, "engine": {
            "engine": "native", "fidelity": "high", "uncertainty": False},
            "policies": {"agent": _pol(0.5, {"drift": 0.25, "charge": 0.75}),
                         "rule_based": _pol(1.0)}},
        "randomised": {"skipped": "no uncertainty"},
    }}


def test_gate_every_engine_or_first_engine():
    report = _report()
    every = rep.gate(report, 0.0)
    assert not every["passed"]
    assert every["checks"] == {"survival:native_fast": True, "survival:native_high": False}
    assert every["reasons"] == [
        "survival (native_high): the agent survived 50 % of 2 episodes, the rule-based "
        "policy 100 %"
    ]
    first = rep.gate(report, 0.0, ("native_fast",))
    assert first["passed"] and first["checks"] == {"survival:native_fast": True}


def test_robustness_table_rows_and_markdown():
    rob = rep.robustness(_report(), ("native_fast",))
    assert [r["flight"] for r in rob["rows"]] == ["native_fast", "native_high"]
    assert [r["gated"] for r in rob["rows"]] == [True, False]
    assert rob["rows"][1]["agent_minus_rule"] == -0.5
    assert rob["rows"][1]["fidelity"] == "high"
    assert rob["skipped"] == {"randomised": "no uncertainty"}
    md = "\n".join(rep.robustness_markdown(rob))
    assert "| `native_high` | 2 x 1.0 | agent | 50 % | 0.0 | wheel_speed_limit 1 | drift 0.25 / " \
           "charge 0.75 | no (reported) |" in md
    assert "- `randomised`: skipped (no uncertainty)" in md


def _quick(mission, **update):
    small = Grid(x=GridAxis(feature="wheel_saturation", points=5),
                 y=GridAxis(feature="battery_charge", points=5))
    settings = mission.validate_settings.model_copy(update={
        "grids": (small,), "backgrounds_per_cell": 4, "survival_episodes": 2,
        "survival_duration": 2 * HOUR, **update})
    return mission.model_copy(update={"validate_": settings})


def test_validate_flies_every_listed_engine(lime, tmp_path):
    mission = _quick(lime, engines=("native_fast", "native_high"), randomised_twin=True,
                     survival_vs_rule="first_engine")
    out = validate_policy(mission, vp.good_policy(lime.observation_spec), tmp_path,
                          backgrounds=vp.synthetic_backgrounds(lime.observation_spec))
    assert list(out["survival"]) == ["native_fast", "native_high", "randomised"]
    assert out["survival"]["native_high"]["engine"] == {
        "engine": "native", "fidelity": "high", "uncertainty": False}
    assert [r["gated"] for r in out["robustness"]["rows"]] == [True, False]
    assert "survival:native_high" not in out["gate"]["checks"]
    assert "survival_native_high_agent" in out["headline"]
    md = (tmp_path / "report.md").read_text()
    assert "## Robustness: every engine, and the randomised twin" in md
    assert "Flight `randomised`: skipped" in md
    fast = out["survival"]["native_fast"]["policies"]["agent"]["time_alive_s"]
    high = out["survival"]["native_high"]["policies"]["agent"]["time_alive_s"]
    assert len(fast) == len(high) == 2
    assert out["survival"]["native_fast"]["seeds"] == out["survival"]["native_high"]["seeds"]


def _basilisk_available() -> bool:
    try:
        import Basilisk  # noqa: F401
    except ImportError:
        if os.environ.get("CI") == "true":
            pytest.fail("CI: the basilisk extra (PyPI bsk) must be installed")
        return False
    return True


def test_survival_on_basilisk_pairs_with_native(lime):
    if not _basilisk_available():
        pytest.skip("the basilisk extra (PyPI bsk) is not installed")
    settings = lime.validate_settings.model_copy(update={
        "survival_episodes": 1, "survival_duration": HOUR})
    res = sv.survival_comparison(lime, vp.constant_policy(0), settings, "basilisk")
    assert res["engine"]["engine"] == "basilisk"
    assert set(res["policies"]) == {"agent", "always_drift", "always_charge",
                                    "always_desaturate", "rule_based"}
    assert res["policies"]["agent"]["action_shares"]["drift"] == 1.0
    assert np.isfinite(res["policies"]["rule_based"]["mean_time_alive_s"])


def test_engines_fly_the_nominal_craft_and_the_randomised_twin_draws(lime_path):
    # Capacity fade to a third: the randomised twin's drifting copies die sooner.
    faded = load_mission(lime_path, ["uncertainty.battery_capacity={uniform:{low:0.3,high:0.35}}"])
    assert sv.has_uncertainty(faded) and not sv.has_uncertainty(sv.flight_mission(faded,
                                                                                  "native_fast"))
    settings = faded.validate_settings.model_copy(update={
        "survival_episodes": 2, "survival_duration": 6 * HOUR})
    drift = vp.constant_policy(0)
    nominal = sv.survival_comparison(faded, drift, settings, "native_fast")
    randomised = sv.survival_comparison(faded, drift, settings, sv.RANDOMISED)
    assert randomised["engine"] == {"engine": "native", "fidelity": "fast", "uncertainty": True}
    alive_nominal = nominal["policies"]["agent"]["time_alive_s"]
    alive_randomised = randomised["policies"]["agent"]["time_alive_s"]
    assert all(r < n for r, n in zip(alive_randomised, alive_nominal, strict=True))
    again = sv.survival_comparison(faded, drift, settings, sv.RANDOMISED)
    assert again["policies"] == randomised["policies"]  # the draws come from the seeds
