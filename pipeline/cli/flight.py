"""``pipeline telemetry`` and ``pipeline emulate``: exercise a flight bundle on the ground.

* ``pipeline telemetry MISSION --out FILE``: a telemetry file from a seeded twin rollout, in
  the mission's column names and units (random actions, or a bundle's policy with ``--bundle``).
* ``pipeline emulate MISSION --bundle BUNDLE``: the twin as host bus computer, streaming
  telemetry over localhost UDP to ``flight-bundle serve`` and executing its commands; compared
  with the in-process evaluation of the same seeded episode.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated

import typer

from pipeline.cli.common import MissionArg, OverridesArg, fail, out
from schemas.errors import PipelineError

app = typer.Typer()

DAY_S = 86400.0


def _bundle_for(config, bundle: Path | None) -> Path:
    if bundle is not None:
        return bundle
    from pipeline.runner import default_run_dir
    from pipeline.stages.bundle import BUNDLE_DIR

    return default_run_dir(config) / "bundle" / BUNDLE_DIR


@app.command()
def telemetry(
    mission: MissionArg,
    overrides: OverridesArg = None,
    out_file: Annotated[
        Path, typer.Option("--out", help="Telemetry file to write: .csv or .jsonl.")
    ] = Path("telemetry.csv"),
    seed: Annotated[int, typer.Option(help="Episode seed.")] = 0,
    days: Annotated[float, typer.Option(help="Rollout length [day].")] = 1.0,
    bundle: Annotated[
        Path | None,
        typer.Option("--bundle", help="Fly the rollout with this bundle's policy (else random)."),
    ] = None,
) -> None:
    """Write a twin rollout as telemetry, in the mission's own column names and units."""
    from pipeline.telemetry_writer import rollout, write_telemetry
    from schemas.loader import load_mission

    try:
        config = load_mission(mission, overrides or ())
        policy = None
        if bundle is not None:
            from flight_bundle import load_bundle

            policy = load_bundle(bundle).policy
        records, stopped = rollout(config, seed, days * DAY_S, policy)
        path = write_telemetry(out_file, config, records)
    except PipelineError as exc:
        fail(exc)
    if stopped:
        out.print(f"[yellow]stopped early[/] {path}: {len(records)} records of the "
                  f"{days * DAY_S / config.episode.decision_interval + 1:.0f} asked for, "
                  f"{len(records[0])} columns: {stopped}")
        return
    out.print(f"[green]ok[/] {path}: {len(records)} records, {len(records[0])} columns")


@app.command()
def emulate(
    mission: MissionArg,
    overrides: OverridesArg = None,
    bundle: Annotated[
        Path | None,
        typer.Option("--bundle", help="Bundle dir or archive (default: the run dir's)."),
    ] = None,
    seed: Annotated[int, typer.Option(help="Episode seed.")] = 0,
    days: Annotated[float, typer.Option(help="Episode length [day].")] = 2.0,
    work: Annotated[
        Path | None, typer.Option("--work", help="Work dir (default <run dir>/emulate/).")
    ] = None,
    port: Annotated[
        int | None,
        typer.Option(
            "--port",
            help="Use a flight-bundle serve already listening on this localhost UDP port "
            "(default: start one on a ground-test copy with every action autonomous).",
        ),
    ] = None,
) -> None:
    """Fly the twin with a running bundle over localhost UDP (all actions autonomous)."""
    from pipeline.emulate import emulate as run_emulation
    from pipeline.runner import default_run_dir
    from schemas.loader import load_mission

    try:
        config = load_mission(mission, overrides or ())
        work_dir = work if work is not None else default_run_dir(config) / "emulate"
        result = run_emulation(
            config, _bundle_for(config, bundle), work_dir, seed, days * DAY_S, port=port
        )
    except PipelineError as exc:
        fail(exc)
    out.print(json.dumps(result.summary(), indent=2))
    if not result.survival_matches:
        out.print("[red]closed-loop survival differs from the in-process evaluation[/]")
        raise typer.Exit(code=1)
    out.print(f"[green]ok[/] closed loop matches in-process survival over {days:g} day(s)")
