"""``pipeline beacons decode``: SatNOGS beacon frames -> telemetry in the mission's columns."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from pipeline.cli.common import MissionArg, OverridesArg, err, fail, out
from schemas.errors import PipelineError

app = typer.Typer(no_args_is_help=True, help="Decode SatNOGS beacon frames into telemetry.")

#: Refusals listed on the terminal before "... and N more" (the file list is complete).
SHOWN = 20


@app.command()
def decode(
    mission: MissionArg,
    frames: Annotated[Path, typer.Argument(
        help="Frames: hex per line, or a SatNOGS DB export (.json, or .csv 'timestamp|frame').")],
    out_file: Annotated[Path, typer.Option(
        "--out", help="Telemetry file to write (.parquet, .csv or .jsonl).")],
    decoder: Annotated[str | None, typer.Option(
        "--decoder", help="satnogs-decoders class, e.g. Cpsat (default: the mission's).")] = None,
    fmt: Annotated[str | None, typer.Option(
        "--format", help="parquet|csv|jsonl (default: from the --out suffix).")] = None,
    overrides: OverridesArg = None,
) -> None:
    """Decode beacon frames and map their fields to the mission's telemetry columns."""
    from pipeline.beacons.ingest import ingest
    from pipeline.beacons.write import format_for, write
    from schemas.loader import load_mission

    try:
        kind = format_for(out_file, fmt)
        config = load_mission(mission, overrides or ())
        result = ingest(config, frames, decoder)
        path = write(result, out_file, kind)
    except PipelineError as exc:
        fail(exc)
    for title, items in (("refused", result.refused), ("skipped", result.skipped),
                         ("note", result.notes)):
        for item in items[:SHOWN]:
            err.print(f"{title}: {item.reason}", markup=False, highlight=False, soft_wrap=True)
        if len(items) > SHOWN:
            err.print(f"{title}: ... and {len(items) - SHOWN} more", markup=False)
    for frame, earlier in result.duplicates[:SHOWN]:
        err.print(f"duplicate: frame {frame} has the bytes of frame {earlier} (kept the earlier)",
                  markup=False)
    coverage = ", ".join(f"{c} {n}" for c, n in result.coverage().items())
    out.print(
        f"[green]ok[/] {path}: {len(result.records)} records from {result.frames} frames "
        f"({result.decoder}, satnogs-decoders {result.decoder_version}); refused "
        f"{len(result.refused)}, skipped {len(result.skipped)}, duplicates "
        f"{len(result.duplicates)}, notes {len(result.notes)}", highlight=False, soft_wrap=True)
    out.print(f"records per column: {coverage}", highlight=False, markup=False, soft_wrap=True)
