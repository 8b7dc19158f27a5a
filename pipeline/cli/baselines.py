"""``pipeline baselines MISSION [OVERRIDES] [--episodes N]``: the baseline survival table.

Runs each constant policy and the rule-based policy on seeded full-length episodes of the twin
and prints survival rate, mean time alive, failures by kind, mean return and, for a mission
with payload actions, the share of decisions spent in them (the payload duty cycle).
"""

from __future__ import annotations

from typing import Annotated

import typer
from rich.table import Table

from pipeline.cli.common import MissionArg, OverridesArg, fail, print_fitted
from schemas.errors import PipelineError

app = typer.Typer()


@app.command()
def baselines(
    mission: MissionArg,
    overrides: OverridesArg = None,
    episodes: Annotated[int, typer.Option("--episodes", "-n", min=1, help="Episodes per policy.")]
    = 20,
    seed: Annotated[int, typer.Option(help="Episode j uses seed + j.")] = 0,
    days: Annotated[
        float | None, typer.Option(help="Episode length in days (default: the mission's).")
    ] = None,
) -> None:
    """Survival of the constant and rule-based policies on the twin."""
    from schemas.loader import load_mission
    from twin.baselines import baseline_policies, evaluate

    try:
        config = load_mission(mission, overrides or ())
    except PipelineError as exc:
        fail(exc)
    duration = None if days is None else days * 86400.0
    length = (duration or float(config.episode.duration)) / 86400.0
    table = Table(title=f"{config.name}: {episodes} episodes of {length:g} days, seeds {seed}..")
    payloads = [a.name for a in config.actions if a.kind == "payload"]
    columns = ["policy", "survival", "mean days alive", "battery", "wheels", "altitude",
               "mean return"] + (["payload duty"] if payloads else [])
    for col in columns:
        table.add_column(col, justify="left" if col == "policy" else "right", no_wrap=True)
    for policy in baseline_policies(config):
        s = evaluate(config, policy, episodes, seed=seed, duration_s=duration)
        f = s.failures
        duty = [f"{sum(s.action_shares.get(n, 0.0) for n in payloads):.0%}"] if payloads else []
        table.add_row(
            s.policy, f"{s.survival_rate:.0%}", f"{s.mean_time_alive_days:.1f}",
            str(f["battery_depleted"]), str(f["wheel_speed_limit"]), str(f["altitude_low"]),
            f"{s.mean_return:.3f}", *duty,
        )
    print_fitted(table)
