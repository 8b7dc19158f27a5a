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
                  f"{len(records[0])} columns: {stopped}", soft_wrap=True, highlight=False)
        return
    out.print(f"[green]ok[/] {path}: {len(records)} records, {len(records[0])} columns",
              soft_wrap=True, highlight=False)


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
    phase: Annotated[int, typer.Option(
        "--phase", help="5: the bundle's own authority, a scripted operator approving through "
        "signed drop-ins, the ledger in --ops, then promote and demote (docs/operations.md).",
    )] = 0,
    ops: Annotated[Path | None, typer.Option(
        "--ops", help="Phase 5: the ops directory (default runs/<mission>/ops).")] = None,
    key: Annotated[Path, typer.Option(
        "--key", help="Phase 5: the key dir (update key; operators/NAME.secret).")] = Path("keys"),
    operator: Annotated[str, typer.Option(
        "--operator", help="Phase 5: the scripted operator's name.")] = "scripted",
    disagree: Annotated[list[str] | None, typer.Option(
        "--disagree", help="Phase 5: ACTION=SHARE, the share of ACTION's recommendations the "
        "scripted operator rejects (repeatable).")] = None,
    pass_every: Annotated[int, typer.Option(
        "--pass-every", help="Phase 5: decisions per pass (ingest and review).")] = 72,
    promote: Annotated[bool, typer.Option(
        "--promote/--no-promote", help="Phase 5: promote then demote after the campaign.")] = True,
    after_days: Annotated[float, typer.Option(
        "--after-days", help="Phase 5: days flown after the promotion, and after the demotion.",
    )] = 1.0,
) -> None:
    """Fly the twin with a running bundle over localhost UDP (all actions autonomous), or a
    phase-5 campaign (--phase 5)."""
    from pipeline.emulate import emulate as run_emulation
    from pipeline.runner import default_run_dir
    from schemas.loader import load_mission

    try:
        config = load_mission(mission, overrides or ())
        work_dir = work if work is not None else default_run_dir(config) / "emulate"
        if phase == 5:
            _phase5(config, _bundle_for(config, bundle), work_dir, ops, key, operator,
                    disagree or [], pass_every, promote, after_days, seed, days)
            return
        if phase != 0:
            raise PipelineError(f"emulate --phase: expected 5 (or none), got {phase}")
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


def _phase5(config, bundle, work_dir, ops, key, name, disagree, pass_every, promote, after_days,
            seed, days) -> None:
    from pipeline.ops.scripted import ScriptedOperator
    from pipeline.phase5 import phase5

    shares = {}
    for item in disagree:
        action, sep, share = item.partition("=")
        try:
            shares[action] = float(share)
        except ValueError:
            sep = ""
        if not sep or action not in config.action_spec.names:
            raise PipelineError(f"emulate --disagree {item!r}: expected ACTION=SHARE with ACTION "
                                f"one of {list(config.action_spec.names)}, e.g. charge=0.05")
    result = phase5(config, bundle, work_dir, ops_dir=ops or Path("runs") / config.name / "ops",
                    key=key, operator=ScriptedOperator(name, shares, seed), seed=seed, days=days,
                    pass_every=pass_every, promote=promote, after_days=after_days,
                    log=lambda m: out.print(m, highlight=False))
    out.print(json.dumps({k: v for k, v in result.items() if k != "status"}, indent=2,
                         default=str))
    for s in result["status"]:
        state = "meets its criteria" if s["eligible"] else "; ".join(s["missing"]) or "-"
        out.print(f"{s['action']}: {s['phase']}: {state}", highlight=False)
    out.print(f"[green]ok[/] phase 5: {result['steps']} decisions over {result['mission_days']:.2f} "
              f"day(s); ledger {work_dir}/phase5.json", highlight=False)
