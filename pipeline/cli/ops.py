"""``pipeline ops``: the operations ledger from the command line.

* ``pipeline ops ingest MISSION OUTBOX|PARQUET...``: downlink into the ledger (idempotent).
* ``pipeline ops status MISSION --bundle B``: per action its phase, each criterion of the
  mission's ``trust:`` section against the evidence, what is missing, demotion flags.
* ``pipeline ops pending MISSION``: recommendations nobody reviewed yet.
* ``pipeline ops review MISSION DECISION approve|reject --operator NAME [--reason TEXT]``.
* ``pipeline ops promote MISSION ACTION --bundle B --key K``: refused unless every criterion
  holds, then a signed authority update in the uplink directory, recorded.
* ``pipeline ops demote MISSION ACTION --bundle B --key K``: no criteria needed.
* ``pipeline ops audit MISSION PROMOTION``: replay a promotion's evidence hash and verdict.

The ledger is ``<ops dir>/ledger.sqlite`` (``--ops``, default ``runs/<mission>/ops``) unless
``--db URL`` or ``$CUBESAT_LEDGER_URL`` names a server. ``ops serve`` and ``ops operator add``
belong to the console.
"""

from __future__ import annotations

import getpass
import json
from pathlib import Path
from typing import Annotated

import typer

from pipeline.cli import ops_console
from pipeline.cli.common import MissionArg, fail, out
from schemas.errors import PipelineError

app = typer.Typer(
    name="ops",
    help="Operations ledger: ingest downlink, review, status against trust criteria, promote.",
    no_args_is_help=True,
    add_completion=False,
)
app.add_typer(ops_console.app)  # serve (H-console)
app.add_typer(ops_console.operator_app, name="operator")  # operator add (H-console)

OpsOpt = Annotated[Path | None, typer.Option(
    "--ops", help="Ops directory (default runs/<mission>/ops): the SQLite ledger, the uplink.")]
DbOpt = Annotated[str | None, typer.Option(
    "--db", help="Database URL (e.g. postgresql+psycopg://user@host/ledger); default the "
                 "ops directory's SQLite file, or $CUBESAT_LEDGER_URL.")]
BundleOpt = Annotated[Path, typer.Option("--bundle", help="The flying bundle (dir or archive).")]
KeyOpt = Annotated[Path, typer.Option("--key", help="The mission's update signing key (file or dir).")]
OperatorOpt = Annotated[str | None, typer.Option(
    "--operator", help="Who decides (default: the login name).")]


def ops_dir_for(mission, ops: Path | None) -> Path:
    """``--ops`` or ``runs/<mission>/ops``."""
    return ops if ops is not None else Path("runs") / mission.name / "ops"


def _open(mission_path: Path, ops: Path | None, db_url: str | None):
    from pipeline.ops.ledger import Ledger
    from schemas.loader import load_mission

    mission = load_mission(mission_path, ())
    ops_dir = ops_dir_for(mission, ops)
    return mission, ops_dir, Ledger.open(ops_dir, db_url)


@app.command()
def ingest(
    mission: MissionArg,
    sources: Annotated[list[Path], typer.Argument(
        help="Outbox directories or packet files, or one decoded .parquet table.")],
    bundle: Annotated[Path | None, typer.Option(
        "--bundle", help="The bundle that flew: its downlink layout, for packets whose meta "
                         "packets are not among SOURCES.")] = None,
    ops: OpsOpt = None,
    db_url: DbOpt = None,
) -> None:
    """Ingest downlink into the ledger: decisions, commands, outcomes, overrides, gaps."""
    from pipeline.ops.ingest import bundle_layouts

    try:
        config, _, ledger = _open(mission, ops, db_url)
        scales = {c.name: c.scale for c in config.observation_spec.components}
        layouts = bundle_layouts(bundle) if bundle is not None else ()
        report = ledger.ingest(sources, config.trust.outcome_decisions, scales, layouts)
    except PipelineError as exc:
        fail(exc)
    for why, n in sorted(report.refused.items()):  # hostile or damaged input, counted
        out.print(f"[yellow]{n} x {why}: not in the ledger[/]", highlight=False)
    if not report.changed:
        out.print(f"[green]ok[/] nothing new: {report.decisions_read} decisions and "
                  f"{report.commands_read} commands already in the ledger", highlight=False)
        return
    out.print(
        f"[green]ok[/] ingest {report.ingest_id}: {report.decisions_new} new decisions (of "
        f"{report.decisions_read}), {report.commands_new} commands, {report.overrides_new} "
        f"overrides, {report.gaps_new} gaps, {report.approvals_matched} approvals matched, "
        f"{report.outcomes_updated} outcomes", highlight=False)
    if report.unkeyed:
        out.print(f"[yellow]{report.unkeyed} decoded rows had no cycle/time/layout (tier 0 lost): "
                  "not in the ledger[/]")
    for cause, rows in report.lost_rows.items():
        out.print(f"[yellow]decoder: {rows} rows lost ({cause})[/]")


@app.command()
def status(
    mission: MissionArg,
    bundle: Annotated[Path | None, typer.Option(
        "--bundle", help="The flying bundle: its actions, authority and validation gate.")] = None,
    ops: OpsOpt = None,
    db_url: DbOpt = None,
    as_json: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False,
) -> None:
    """Per action: phase, each criterion against the ledger's evidence, what is missing."""
    from pipeline.ops.promote import status as action_status

    try:
        config, _, ledger = _open(mission, ops, db_url)
        rows = action_status(ledger, config.trust, bundle, list(config.action_spec.names))
        latest = ledger.latest_time_s()
    except PipelineError as exc:
        fail(exc)
    if as_json:
        out.print_json(json.dumps({"latest_s": latest, "actions": [s.to_json() for s in rows]}))
        return
    out.print(f"ledger latest decision at mission time {latest if latest is not None else '-'} s",
              highlight=False)
    for s in rows:
        mark = "[green]meets criteria[/]" if s.eligible else "[yellow]waits[/]"
        if s.phase == "autonomous":
            mark = "[cyan]autonomous[/]"
        out.print(f"[bold]{s.action}[/]: phase {s.phase}, {mark}  evidence {s.evidence_hash[:16]}",
                  highlight=False)
        for c in s.criteria:
            tick = "[green]ok[/]  " if c.holds else "[red]no[/]  "
            extra = f"  -> {c.missing}" if not c.holds else ""
            out.print(f"    {tick}{c.name}: need {c.needed}, have {c.have}{extra}",
                      highlight=False, markup=True)
        for flag in s.demote_flags:
            out.print(f"    [red]demote?[/] {flag}", highlight=False)


@app.command()
def pending(
    mission: MissionArg,
    ops: OpsOpt = None,
    db_url: DbOpt = None,
    limit: Annotated[int, typer.Option(help="At most this many, newest first.")] = 20,
) -> None:
    """Recommendations awaiting an operator's review, newest first."""
    try:
        _, _, ledger = _open(mission, ops, db_url)
        rows = ledger.pending(limit)
    except PipelineError as exc:
        fail(exc)
    for r in rows:
        probs = ", ".join(f"{a} {p:.2f}" for a, p in r["probs"].items() if p is not None)
        stale = "  (superseded)" if r["superseded"] else ""
        out.print(f"{r['id']}: t={r['time_s']:g} s cycle {r['cycle']}: {r['action']} [{probs}]{stale}",
                  highlight=False)
    if not rows:
        out.print("nothing pending")


@app.command()
def review(
    mission: MissionArg,
    decision: Annotated[int, typer.Argument(help="The decision id (pipeline ops pending).")],
    verdict: Annotated[str, typer.Argument(help="approve or reject.")],
    operator: OperatorOpt = None,
    reason: Annotated[str, typer.Option("--reason", help="Why (required to reject).")] = "",
    ops: OpsOpt = None,
    db_url: DbOpt = None,
) -> None:
    """Record an operator's approval or rejection of one recommendation."""
    try:
        _, _, ledger = _open(mission, ops, db_url)
        row = ledger.record_review(decision, verdict, operator or getpass.getuser(), reason)
    except PipelineError as exc:
        fail(exc)
    out.print(f"[green]ok[/] decision {decision} {row['verdict']} by {row['operator']}",
              highlight=False)


def _change(do, mission, action, bundle, key, operator, uplink, ops, db_url, **extra):
    """Run a promotion or demotion against the ledger; its signed update goes to ``uplink``."""
    try:
        config, ops_dir, ledger = _open(mission, ops, db_url)
        return do(ledger, config.trust, action, bundle=bundle, key=key,
                  uplink=uplink or ops_dir / "uplink", operator=operator or getpass.getuser(),
                  **extra)
    except PipelineError as exc:
        fail(exc)


@app.command()
def promote(
    mission: MissionArg,
    action: Annotated[str, typer.Argument(help="The action to make autonomous.")],
    bundle: BundleOpt,
    key: KeyOpt,
    operator: OperatorOpt = None,
    uplink: Annotated[Path | None, typer.Option(
        "--uplink", help="Where the signed update goes (default <ops dir>/uplink).")] = None,
    ops: OpsOpt = None,
    db_url: DbOpt = None,
) -> None:
    """Promote ACTION to autonomous: refused unless every criterion holds."""
    from pipeline.ops.promote import promote as do_promote

    change = _change(do_promote, mission, action, bundle, key, operator, uplink, ops, db_url)
    out.print(f"[green]ok[/] {action} promoted to autonomous (promotion {change.promotion_id}, "
              f"evidence {change.evidence_hash[:16]}): signed update {change.update_dir}; drop it "
              "into the exchange directory", highlight=False)


@app.command()
def demote(
    mission: MissionArg,
    action: Annotated[str, typer.Argument(help="The action to return to recommend.")],
    bundle: BundleOpt,
    key: KeyOpt,
    operator: OperatorOpt = None,
    reason: Annotated[str, typer.Option("--reason", help="Why (default: the demotion flags).")] = "",
    uplink: Annotated[Path | None, typer.Option(
        "--uplink", help="Where the signed update goes (default <ops dir>/uplink).")] = None,
    ops: OpsOpt = None,
    db_url: DbOpt = None,
) -> None:
    """Return ACTION to recommend (no criteria needed)."""
    from pipeline.ops.promote import demote as do_demote

    change = _change(do_demote, mission, action, bundle, key, operator, uplink, ops, db_url,
                     reason=reason)
    out.print(f"[green]ok[/] {action} demoted to recommend (promotion {change.promotion_id}): "
              f"signed update {change.update_dir}", highlight=False)


@app.command()
def audit(
    mission: MissionArg,
    promotion: Annotated[int, typer.Argument(help="The promotion id.")],
    ops: OpsOpt = None,
    db_url: DbOpt = None,
) -> None:
    """Replay a promotion: re-hash its evidence rows from the ledger and re-check the criteria."""
    from pipeline.ops.promote import replay

    try:
        _, _, ledger = _open(mission, ops, db_url)
        result = replay(ledger, promotion)
    except PipelineError as exc:
        fail(exc)
    out.print_json(json.dumps(result))
    if not result["hash_matches"]:
        raise typer.Exit(code=1)
