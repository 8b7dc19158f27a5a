"""``pipeline downlink decode|report|plot|compare`` and ``pipeline replay`` (parse and print only)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from pipeline.cli.common import fail, out
from schemas.errors import PipelineError

#: ``pipeline replay`` (a top-level command); the ``pipeline downlink`` group is :data:`downlink_app`.
app = typer.Typer()

downlink_app = typer.Typer(help="Decode downlink packets to Parquet and report on them.",
                           no_args_is_help=True)

InputsArg = Annotated[list[Path], typer.Argument(help="Packet files or outbox directories.")]
LayoutOpt = Annotated[
    list[Path] | None,
    typer.Option("--layout", help="Layout JSON, for when the meta packets were not received."),
]
BundleOpt = Annotated[
    list[Path] | None,
    typer.Option("--bundle", help="Flight bundle (directory or .tar.zst) that flew: its layout "
                                  "decodes the packets without their meta packets."),
]


def _bundle_layout(path: Path):
    from flight_bundle import load_bundle
    from flight_bundle.downlink import config_for_bundle, layout_for_bundle

    bundle = load_bundle(path)
    return layout_for_bundle(bundle, config_for_bundle(bundle))


def _decode(inputs: list[Path], layout: list[Path] | None, bundle: list[Path] | None = None):
    from pipeline.downlink.decode import decode
    from pipeline.downlink.meta import load_layout

    missing = [str(p) for p in inputs if not p.exists()]
    if missing:
        from schemas.errors import PacketError

        raise PacketError(f"downlink: no such input {missing}; give packet files or directories")
    return decode(inputs, layouts=[load_layout(p) for p in layout or ()]
                  + [_bundle_layout(p) for p in bundle or ()])


@downlink_app.command("decode")
def decode_cmd(
    inputs: InputsArg,
    out_path: Annotated[Path, typer.Option("--out", help="Decision table (.parquet).")],
    layout: LayoutOpt = None,
    bundle: BundleOpt = None,
) -> None:
    """Decode packets into one tidy Parquet table (+ events table and sidecar schema)."""
    from pipeline.downlink.decode import write_tables

    try:
        decoded = _decode(inputs, layout, bundle)
    except PipelineError as exc:
        fail(exc)
    paths = write_tables(decoded, out_path)
    out.print(
        f"decoded {decoded.packets} packets: {decoded.decisions.height} decision rows, "
        f"{decoded.events.height} events; {len(decoded.damaged)} damaged, "
        f"{len(decoded.gaps)} gaps, {decoded.duplicates} duplicates, "
        f"{decoded.observation_unrecoverable} observations unrecoverable (telemetry lost); "
        f"{len(decoded.runs)} runs; rows lost: {_lost(decoded)}; refused onboard: "
        f"{sum(n for _, n in decoded.refused)} -> "
        + ", ".join(str(p) for p in paths.values())
    )
    for check in decoded.checks:
        out.print(check)


def _lost(d) -> str:
    lost = d.lost_rows()
    return ", ".join(f"{cause} {n}" for cause, n in sorted(lost.items())) if lost else "none counted"


@downlink_app.command("report")
def report_cmd(inputs: InputsArg, layout: LayoutOpt = None, bundle: BundleOpt = None) -> None:
    """Print rows lost per cause, refused records by reason, sequence gaps, thinning, rejected
    packets and the onboard events as tables."""
    try:
        d = _decode(inputs, layout, bundle)
    except PipelineError as exc:
        fail(exc)
    out.print(f"{d.packets} packets, {d.decisions.height} decision rows, "
              f"{d.events.height} events, {d.duplicates} duplicates, "
              f"{d.repeated_acks} update acknowledgements repeated after a restart (kept once), "
              f"{d.observation_unrecoverable} observations sent as residuals whose telemetry "
              "was lost (null in the table)")
    runs = Table("run", "run id", "directories", title="Runs")
    for i, (r, rid) in enumerate(zip(d.runs, d.run_ids, strict=True)):
        runs.add_row(str(i), f"0x{rid:08x}" if rid >= 0 else "-", r)
    lost = Table("cause", "rows", "run", "stream", "detail", title=f"Rows not recovered ({_lost(d)})")
    for x in d.losses:
        if x.cause != "refused record":
            lost.add_row(x.cause, str(x.rows), str(x.run), x.stream, x.detail)
    refused = Table("rows", "reason (numbers as #)",
                    title=f"Refused records ({sum(n for _, n in d.refused)} rows, in the table)")
    for reason, n in d.refused:
        refused.add_row(str(n), reason)
    for table in (runs, lost, refused):
        out.print(table)
    for check in d.checks:
        out.print(check)
    from pipeline.downlink.timebase import utc_text

    epochs = {lo.epoch_utc for lo in d.layouts.values()} - {None}
    epoch = next(iter(epochs)) if len(epochs) == 1 else None  # UTC only when it is unambiguous
    gaps = Table("run", "APID", "stream", "after seq", "before seq", "missing packets", "after time [s]",
                 "before time [s]", "after [UTC]", "before [UTC]", title="Sequence gaps")
    for g in d.gaps:
        gaps.add_row(str(g.run), f"0x{g.apid:03x}", g.stream, str(g.after_seq), str(g.before_seq),
                     str(g.missing), f"{g.after_time_s:.0f}", f"{g.before_time_s:.0f}",
                     utc_text(g.after_time_s, epoch), utc_text(g.before_time_s, epoch))
    thin = Table("APID", "tier", "window first cycle", "records", "k", "kept", "thinned",
                 title="Thinning")
    for t in d.thinning:
        thin.add_row(f"0x{t.apid:03x}", str(t.tier), str(t.window_first_cycle),
                     str(t.window_records), str(t.k), str(t.kept), str(t.thinned))
    bad = Table("source", "offset", "bytes", "APID", "seq", "reason", title="Rejected packets")
    for x in d.damaged:
        bad.add_row(x.source, str(x.offset), str(x.length),
                    "-" if x.apid is None else f"0x{x.apid:03x}",
                    "-" if x.seq is None else str(x.seq), x.reason)
    for table in (gaps, thin, bad, _events_table(d.events)):
        out.print(table)


#: Event kinds a report counts but does not list (one per cycle or per health period).
ROUTINE_EVENTS = ("health", "command")
MAX_EVENT_ROWS = 50


def _events_table(events) -> Table:
    """The onboard events that explain what the packets show (starts and stops next to a gap, a
    swap, an update refused, a downlink state slot found damaged), routine kinds only counted."""
    import polars as pl

    kinds = events.group_by("kind").len().sort("kind").iter_rows()
    table = Table("time [s]", "time [UTC]", "kind", "detail", title="Onboard events ("
                  + (", ".join(f"{k} {n}" for k, n in kinds) or "none") + ")")
    listed = events.filter(~pl.col("kind").is_in(ROUTINE_EVENTS))
    if "time [UTC]" not in listed.columns:
        listed = listed.with_columns(pl.lit(None).alias("time [UTC]"))
    for t, utc, kind, detail in listed.head(MAX_EVENT_ROWS).select(
            "time [s]", "time [UTC]", "kind", "detail").iter_rows():
        table.add_row("-" if t is None else f"{t:.0f}",
                      "-" if utc is None else utc.strftime("%Y-%m-%dT%H:%M:%SZ"), kind,
                      detail if len(detail) <= 240 else detail[:237] + "...")
    if listed.height > MAX_EVENT_ROWS:
        table.add_row("", "", f"... {listed.height - MAX_EVENT_ROWS} more in the events table (decode --out)")
    return table


@downlink_app.command("plot")
def plot_cmd(
    inputs: Annotated[list[Path], typer.Argument(help="Packet files, outbox directories, or a "
                                                      "decoded .parquet.")],
    out_path: Annotated[Path, typer.Option("--out", help="Timeline image (.png).")],
    title: Annotated[str, typer.Option(help="Figure title.")] = "",
) -> None:
    """Draw a timeline of battery, wheel speeds and the chosen action (PNG)."""
    from pipeline.downlink.compare import load_decisions
    from pipeline.downlink.plot import plot_timeline

    try:
        table, columns = load_decisions(inputs)
        path = plot_timeline(table, columns, out_path, title)
    except PipelineError as exc:
        fail(exc)
    out.print(f"plotted {table.height} decisions -> {path}")


@downlink_app.command("compare")
def compare_cmd(
    onboard: Annotated[Path, typer.Argument(help="Onboard downlink: packets dir or decoded .parquet.")],
    ground: Annotated[Path, typer.Argument(help="Ground replay: packets dir or decoded .parquet.")],
    tolerance: Annotated[float, typer.Option(
        help="Largest accepted difference of a probability or observation component.")] = 1e-3,
    out_path: Annotated[Path | None, typer.Option("--out", help="Write the disagreements (.csv).")] = None,
) -> None:
    """Line up onboard and ground decisions on record time and list every disagreement.

    Exits 1 when they disagree anywhere, 0 when they agree.
    """
    from pipeline.downlink.compare import compare, load_decisions

    try:
        a, _ = load_decisions([onboard])
        b, _ = load_decisions([ground])
        result = compare(a, b, tolerance)
    except PipelineError as exc:
        fail(exc)
    d = result.disagreements
    out.print(f"{result.matched} records lined up on time; {result.onboard_only} onboard only, "
              f"{result.ground_only} ground only; {d.height} disagreements "
              + (str(result.by_field()) if d.height else "(they agree)"))
    if d.height:
        table = Table(*d.columns, title="Disagreements")
        for row in d.iter_rows():
            table.add_row(*("" if v is None else f"{v:.6g}" if isinstance(v, float) else str(v)
                            for v in row))
        out.print(table)
    if out_path is not None:
        d.write_csv(out_path)
        out.print(f"-> {out_path}")
    if d.height:
        raise typer.Exit(code=1)


@app.command("replay")
def replay_cmd(
    bundle: Annotated[Path, typer.Argument(help="Flight bundle directory or .tar.zst archive.")],
    telemetry: Annotated[Path, typer.Argument(help="Historical telemetry: .csv, .jsonl or .parquet.")],
    out_dir: Annotated[Path, typer.Option("--out", help="Directory for the packets and tables.")],
    fmt: Annotated[str, typer.Option("--format", help="ccsds (packets) or jsonl.")] = "ccsds",
) -> None:
    """Run a bundle over historical telemetry on the ground, writing the onboard records."""
    from pipeline.downlink.replay import replay

    if fmt not in ("ccsds", "jsonl"):
        from schemas.errors import PacketError

        fail(PacketError(f"replay --format {fmt!r}: expected ccsds or jsonl"))
    try:
        result = replay(bundle, telemetry, out_dir, fmt)
    except PipelineError as exc:
        fail(exc)
    out.print(f"replayed {result.cycles} cycles ({result.recommendations} recommendations, "
              f"{result.refused} refused) -> {result.packets} packets in {out_dir}"
              + ("; " + ", ".join(str(p) for p in result.tables.values()) if result.tables else ""))
