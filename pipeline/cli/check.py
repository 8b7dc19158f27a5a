"""``pipeline check MISSION [OVERRIDES]``: validate a mission file, print it with units, and
tell the mission's story (orbit, power and momentum per action, ranges the twin would break)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from pipeline.cli.common import MissionArg, OverridesArg, fail, out, print_fitted
from schemas.errors import PipelineError

app = typer.Typer()


def _pct(x: float) -> str:
    return "n/a" if not math.isfinite(x) else f"{100 * x:.1f} %"


def story_lines(story) -> list[str]:
    """The orbit in three lines."""
    o = story.orbit
    sso = "sun-synchronous" if o.sun_synchronous else "not sun-synchronous"
    return [
        f"orbit    {o.perigee_km:.0f} x {o.apogee_km:.0f} km, {o.inclination_deg:.1f} deg, "
        f"period {o.period_s / 60:.1f} min, node drift {o.node_drift_deg_day:+.3f} deg/day ({sso})",
        f"         ascending node at {o.ltan_h:04.1f} h local time at the epoch; beta "
        f"{o.beta_deg[0]:+.1f} deg ({o.beta_deg[1]:+.1f} .. {o.beta_deg[2]:+.1f} over "
        f"{o.days:g} days)",
        f"         eclipse {_pct(o.eclipse_fraction[0])} of an orbit ({_pct(o.eclipse_fraction[1])}"
        f" .. {_pct(o.eclipse_fraction[2])}), longest {o.longest_eclipse_s / 60:.1f} min",
    ]


def battery_lines(story) -> list[str]:
    """The battery and its charger (CC-CV) in one line."""
    b = story.battery
    if b is None:
        return []
    current = ("the panels' power" if not math.isfinite(b.charge_current_A)
               else f"{b.charge_current_A:.3g} A")
    source = "declared" if b.voltage_declared else "the OCV curve's top"
    return [f"battery  {b.capacity_J / 3600.0:.3g} W*h, charged CC-CV: current up to {current}, "
            f"then held at {b.charge_voltage_V:.3f} V ({source}), tapering to zero at "
            f"{_pct(b.full_fraction)} charge"]


def budget_table(story) -> Table:
    """Each action held alone: power, depth of discharge, momentum."""
    table = Table(title="each action held alone (native fast twin, half-full battery, still "
                        "wheels, 3 orbits)", title_justify="left")
    for name in ("action", "net power, orbit avg", "in eclipse", "DoD, longest eclipse",
                 "wheel build-up / orbit", "held alone"):
        table.add_column(name, justify="left" if name in ("action", "held alone") else "right",
                         no_wrap=True)
    for b in story.budgets:
        eclipse = "n/a" if not math.isfinite(b.eclipse_power_W) else f"{b.eclipse_power_W:+.2f} W"
        table.add_row(b.action, f"{b.net_power_W:+.2f} W", eclipse, _pct(b.longest_eclipse_dod),
                      f"{100 * b.wheel_growth_per_orbit:+.1f} %", b.failure or "survives")
    return table


def case_lines(story) -> list[str]:
    """The validate stage's cases and checks in words, with the rule-based policy's score."""
    lines = ["validate (the gate's cases; rule = the mission's rule-based policy on a short "
             "rollout's states)"]
    for c in story.cases:
        rule = "" if c.rule_pass_rate is None else f"  [rule {_pct(c.rule_pass_rate)}]"
        lines.append(f"  {c.name}: {c.text}{rule}")
    return lines


def warning_lines(story) -> list[str]:
    """What the file says or declares that the twin contradicts."""
    lines = [f"warning: {w}" for w in story.orbit.warnings]
    for c in story.cases:
        if c.rule_fails:
            lines.append(
                f"warning: validate.sanity_cases[{c.name}]: the mission's rule-based policy "
                f"passes it in {_pct(c.rule_pass_rate)} of states, {_pct(c.needed)} needed: the "
                "case asks for more than the operator's rule does (every agent taught by the rule "
                "would fail it); hint: narrow its region or change its action"
            )
    for column, unit, declared, limit in (story.battery.below_limit if story.battery else ()):
        lines.append(
            f"warning: telemetry.columns.{column}: valid_range [{declared[0]:g}, {declared[1]:g}] "
            f"{unit} tops out below the charge voltage ({limit:.4g} {unit}, battery."
            "charge_voltage or the OCV curve's top): a full battery held there by its charger "
            "writes records this range refuses"
        )
    for r in story.ranges:
        unit = f" {r.unit}" if r.unit else ""
        lines.append(
            f"warning: telemetry.columns.{r.column}: valid_range [{r.declared[0]:g}, "
            f"{r.declared[1]:g}]{unit} is narrower than what the twin writes in a day "
            f"({r.produced[0]:.4g} .. {r.produced[1]:.4g}{unit}): such records would be refused"
        )
    return lines


@app.command()
def check(
    mission: MissionArg,
    overrides: OverridesArg = None,
    story: Annotated[bool, typer.Option(help="Tell the mission's story: orbit, power and "
                                        "momentum per action, telemetry ranges.")] = True,
    override: Annotated[Path | None, typer.Option("--override", help="A mission override file "
                                                  "(as `pipeline tune` writes).")] = None,
) -> None:
    """Validate a mission file, print the resolved mission with units and its story."""
    from pipeline.cli.show import mission_table
    from schemas.loader import load_mission

    try:
        if override is not None:
            from pipeline.tune.overrides import override_args

            overrides = [*override_args(override), *(overrides or ())]
        config = load_mission(mission, overrides or ())
    except PipelineError as exc:
        fail(exc)
    print_fitted(mission_table(config, source=str(mission)))
    from schemas.uncertainty import describe

    for line in describe(config):
        out.print(line, highlight=False, markup=False, soft_wrap=True)
    from schemas.derived_reward import derived_reward_lines
    from schemas.derived_train import derived_lines

    for line in [*derived_reward_lines(config), *derived_lines(config)]:
        out.print(line, highlight=False, markup=False, soft_wrap=True)
    if story:
        from pipeline.story import mission_story

        told = mission_story(config)
        for line in story_lines(told) + battery_lines(told):
            out.print(line, highlight=False, markup=False, soft_wrap=True)
        print_fitted(budget_table(told))
        for line in case_lines(told):
            out.print(line, highlight=False, markup=False, soft_wrap=True)
        for line in warning_lines(told):
            out.print(line, style="yellow", highlight=False, markup=False, soft_wrap=True)
    out.print(f"[green]ok[/] {mission}: mission {config.name!r} is valid")
