"""``pipeline downlink decode|report``: the ground decoder's command line (parse and print only)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from pipeline.cli import app, fail, out
from schemas.errors import PipelineError

downlink_app = typer.Typer(help="Decode downlink packets to Parquet and report on them.",
                           no_args_is_help=True)
app.add_typer(downlink_app, name="downlink")

InputsArg = Annotated[list[Path], typer.Argument(help="Packet files or outbox directories.")]
LayoutOpt = Annotated[
    list[Path] | None,
    typer.Option("--layout", help="Layout JSON, for when the meta packets were not received."),
]


def _decode(inputs: list[Path], layout: list[Path] | None):
    from pipeline.downlink import decode, load_layout

    missing = [str(p) for p in inputs if not p.exists()]
    if missing:
        from schemas.errors import PacketError

        raise PacketError(f"downlink: no such input {missing}; give packet files or directories")
    return decode(inputs, layouts=[load_layout(p) for p in layout or ()])


@downlink_app.command("decode")
def decode_cmd(
    inputs: InputsArg,
    out_path: Annotated[Path, typer.Option("--out", help="Decision table (.parquet).")],
    layout: LayoutOpt = None,
) -> None:
    """Decode packets into one tidy Parquet table (+ events table and sidecar schema)."""
    from pipeline.downlink import write_tables

    try:
        decoded = _decode(inputs, layout)
    except PipelineError as exc:
        fail(exc)
    paths = write_tables(decoded, out_path)
    out.print(
        f"decoded {decoded.packets} packets: {decoded.decisions.height} decision rows, "
        f"{decoded.events.height} events; {len(decoded.damaged)} damaged, "
        f"{len(decoded.gaps)} gaps, {decoded.duplicates} duplicates -> "
        + ", ".join(str(p) for p in paths.values())
    )


@downlink_app.command("report")
def report_cmd(inputs: InputsArg, layout: LayoutOpt = None) -> None:
    """Print sequence gaps, thinning and rejected packets as tables."""
    try:
        d = _decode(inputs, layout)
    except PipelineError as exc:
        fail(exc)
    out.print(f"{d.packets} packets, {d.decisions.height} decision rows, "
              f"{d.events.height} events, {d.duplicates} duplicates")
    gaps = Table("APID", "stream", "after seq", "before seq", "missing", "after time [s]",
                 "before time [s]", title="Sequence gaps")
    for g in d.gaps:
        gaps.add_row(f"0x{g.apid:03x}", g.stream, str(g.after_seq), str(g.before_seq),
                     str(g.missing), f"{g.after_time_s:.0f}", f"{g.before_time_s:.0f}")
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
    for table in (gaps, thin, bad):
        out.print(table)
