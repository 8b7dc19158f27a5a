"""The mission's story `pipeline check` tells: orbit geometry against closed forms, the
description checked against the orbit, per-action budgets, ranges the twin would break."""

from __future__ import annotations

import math

import pytest

from pipeline.story import (
    SUN_SYNCHRONOUS_RATE,
    action_budgets,
    case_stories,
    orbit_story,
    range_warnings,
)
from schemas.loader import load_mission
from schemas.orbit import J2_EARTH, MU_EARTH, R_EARTH
from tests.conftest import MISSIONS


def _short(lime_path, *overrides):
    return load_mission(lime_path, ["episode.duration=\"2 day\"", *overrides])


def test_eclipse_fraction_at_zero_beta_matches_the_cylinder(lime_path):
    # lime's epoch is the March equinox with the node at the Sun's right ascension: beta ~ 0.
    story = orbit_story(_short(lime_path), step_s=5.0, samples=3)
    assert abs(story.beta_deg[0]) < 1.0
    r = R_EARTH + 500e3
    closed = math.acos(math.sqrt(r * r - R_EARTH * R_EARTH) / r) / math.pi
    assert story.eclipse_fraction[0] == pytest.approx(closed, abs=0.005)
    assert story.longest_eclipse_s == pytest.approx(closed * story.period_s, abs=15.0)
    assert abs(story.ltan_h - 12.0) < 0.2 or abs(story.ltan_h) < 0.2


def _sso_inclination(alt_m: float) -> float:
    a = R_EARTH + alt_m
    n = math.sqrt(MU_EARTH / a**3)
    return math.degrees(math.acos(-SUN_SYNCHRONOUS_RATE / (1.5 * n * J2_EARTH * (R_EARTH / a) ** 2)))


def test_a_dawn_dusk_description_with_a_noon_node_is_flagged(lime_path):
    inc = _sso_inclination(500e3)
    noon = _short(lime_path, f'orbit.inclination="{inc:.4f} deg"',
                  'description="3U in a dawn-dusk sun-synchronous orbit"')
    story = orbit_story(noon, samples=3)
    assert story.sun_synchronous
    assert any("dawn-dusk" in w and "12.0 h" in w for w in story.warnings), story.warnings
    # The node a quarter day of right ascension later is a dawn-dusk orbit: no warning.
    dawn = _short(lime_path, f'orbit.inclination="{inc:.4f} deg"', 'orbit.raan="90 deg"',
                  'description="3U in a dawn-dusk sun-synchronous orbit"')
    told = orbit_story(dawn, samples=3)
    assert abs(told.ltan_h - 18.0) < 0.2 and told.warnings == ()
    # Near beta 66 deg at 500 km the orbit never enters the shadow.
    assert told.eclipse_fraction[0] == 0.0


def test_sun_synchronous_claim_on_an_iss_orbit_is_flagged(lime_path):
    story = orbit_story(_short(lime_path, 'description="a sun-synchronous 3U"'), samples=2)
    assert not story.sun_synchronous
    assert any("sun-synchronous" in w and "orbit.inclination" in w for w in story.warnings)


def test_each_action_held_alone(lime_path):
    mission = _short(lime_path)
    budgets = {b.action: b for b in action_budgets(mission, orbits=1, longest_eclipse_s=2000.0)}
    assert set(budgets) == {"drift", "charge", "desaturate"}
    # Pointing the panels at the Sun charges more than drifting; in eclipse every action drains.
    assert budgets["charge"].net_power_W > budgets["drift"].net_power_W
    for b in budgets.values():
        assert b.eclipse_power_W < 0
        capacity = float(mission.battery.capacity)
        assert b.longest_eclipse_dod == pytest.approx(-b.eclipse_power_W * 2000.0 / capacity)
    # A bigger battery halves the depth of discharge.
    big = _short(lime_path, f'battery.capacity="{2 * float(mission.battery.capacity)} J"')
    drift = next(b for b in action_budgets(big, orbits=1, longest_eclipse_s=2000.0)
                 if b.action == "drift")
    assert drift.longest_eclipse_dod == pytest.approx(budgets["drift"].longest_eclipse_dod / 2,
                                                      rel=0.05)


def test_a_valid_range_narrower_than_the_twin_is_reported(lime_path):
    mission = _short(lime_path)
    assert range_warnings(mission, days=0.1) == ()
    narrow = _short(lime_path, "telemetry.columns.EPS_BATT_V.valid_range=[7.0,7.2]")
    warnings = range_warnings(narrow, days=0.1)
    assert [w.column for w in warnings] == ["EPS_BATT_V"]
    lo, hi = warnings[0].produced
    assert lo < 7.0 or hi > 7.2


def test_ranges_are_compared_in_the_unit_after_decoding_and_scaling():
    """The 2U writes raw counts (wheels in counts of 0.5 rpm, uint16; temperatures as codes):
    its ranges are in rpm and degC, so a day of the twin breaks none of them."""
    twou = load_mission(MISSIONS / "twou.yaml", ['episode.duration="2 day"'])
    assert range_warnings(twou, days=0.1) == ()
    narrow = load_mission(MISSIONS / "twou.yaml", [
        'episode.duration="2 day"', "telemetry.columns.rw_x_count.valid_range=[-1,1]"])
    assert [w.column for w in range_warnings(narrow, days=0.1)] == ["rw_x_count"]


def test_cases_in_words_and_scored_on_the_rule(lime_path):
    cases = {c.name: c for c in case_stories(_short(lime_path))}
    low = cases["battery_low_sunlit_charge"]
    assert low.text.startswith("battery 0-15 %, wheels 0-25 %, sunlit -> charge")
    assert cases["wheels_low_not_desaturate"].text.split(" -> ")[1].startswith("not desaturate")
    assert cases["charge_rises_as_battery_falls"].kind == "monotone"
    assert not any(c.rule_fails for c in cases.values())
    # The schema's default region (wheels up to 50 %) asks the rule to charge where it dumps.
    wide = _short(lime_path, "validate.sanity_cases.0.region.wheel_saturation.high=0.5")
    low = {c.name: c for c in case_stories(wide)}["battery_low_sunlit_charge"]
    assert low.rule_fails and low.rule_pass_rate < 0.9


def test_the_charging_voltage_stops_at_the_charger_limit(lime_path):
    """lime charges to full within hours: its voltage reaches the CC-CV limit (the OCV curve's
    top, 8.4 V) and never passes it, so a range up to the limit refuses nothing."""
    at_limit = _short(lime_path, "telemetry.columns.EPS_BATT_V.valid_range=[5,8.4]")
    assert [w.column for w in range_warnings(at_limit, days=0.1)] == []
    below = _short(lime_path, "telemetry.columns.EPS_BATT_V.valid_range=[5,8.39]")
    (warning,) = range_warnings(below, days=0.1)
    assert warning.produced[1] == pytest.approx(8.4, abs=1e-9)
    # a declared charger voltage moves the ceiling with it
    higher = _short(lime_path, "battery.charge_voltage=8.45 V",
                    "telemetry.columns.EPS_BATT_V.valid_range=[5,8.4]")
    (warning,) = range_warnings(higher, days=0.1)
    assert 8.4 < warning.produced[1] <= 8.45 + 1e-9


def test_the_battery_line_states_the_charger(lime_path):
    from pipeline.cli.check import battery_lines
    from pipeline.story import MissionStory, battery_story

    story = MissionStory(orbit=None, budgets=(), battery=battery_story(_short(lime_path)))
    (line,) = battery_lines(story)
    assert "5 W*h" in line and "8.400 V (the OCV curve's top)" in line
    assert "current up to the panels' power" in line and "100.0 % charge" in line
    declared = battery_story(_short(lime_path, "battery.charge_voltage=8.45 V",
                                    "battery.charge_current=2 A"))
    (line,) = battery_lines(MissionStory(orbit=None, budgets=(), battery=declared))
    assert "current up to 2 A" in line and "8.450 V (declared)" in line


def test_a_pyramid_rule_passes_the_wheels_high_case():
    """sixu's four wheels start at the minimum-norm split of their momentum (no null motion), so
    the backgrounds' wheel signs never cancel: every wheel high is momentum the rule dumps."""
    sixu = load_mission(MISSIONS / "sixu.yaml", ['episode.duration="2 day"'])
    cases = {c.name: c for c in case_stories(sixu)}
    case = cases["wheels_high_desaturate"]
    assert case.rule_pass_rate >= case.needed, case.rule_pass_rate


def test_a_voltage_range_below_the_charge_voltage_is_flagged():
    """twou's cell charges to 8.4 V: a range that tops out at 8.3 V refuses a full battery's
    records whether or not a day of random actions fills it."""
    from pipeline.cli.check import warning_lines
    from pipeline.story import MissionStory, battery_story

    assert battery_story(load_mission(MISSIONS / "twou.yaml")).below_limit == ()
    narrow = load_mission(MISSIONS / "twou.yaml",
                          ["telemetry.columns.eps_vbat_mv.valid_range=[5500,8300]"])
    ((column, unit, declared, limit),) = battery_story(narrow).below_limit
    assert (column, unit, declared) == ("eps_vbat_mv", "mV", (5500.0, 8300.0))
    assert limit == pytest.approx(8400.0)

    class Orbit:
        warnings = ()

    (line,) = warning_lines(MissionStory(orbit=Orbit(), budgets=(), battery=battery_story(narrow)))
    assert line.startswith("warning: telemetry.columns.eps_vbat_mv: valid_range [5500, 8300] mV "
                           "tops out below the charge voltage (8400 mV")
