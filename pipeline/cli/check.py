"""``pipeline check MISSION [OVERRIDES]``: validate a mission file and print it with units."""

from __future__ import annotations

import typer

from pipeline.cli.common import MissionArg, OverridesArg, fail, out
from schemas.errors import PipelineError

app = typer.Typer()


@app.command()
def check(mission: MissionArg, overrides: OverridesArg = None) -> None:
    """Validate a mission file and print the resolved mission with units."""
    from pipeline.cli.show import mission_table
    from schemas.loader import load_mission

    try:
        config = load_mission(mission, overrides or ())
    except PipelineError as exc:
        fail(exc)
    out.print(mission_table(config, source=str(mission)))
    out.print(f"[green]ok[/] {mission}: mission {config.name!r} is valid")
