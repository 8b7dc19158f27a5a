"""``pipeline run``: parse, call :func:`pipeline.runner.run_pipeline`, print progress and a summary."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated

import typer

from pipeline.cli.common import (
    AddressOpt,
    CpusPerTrialOpt,
    ExecutorOpt,
    MaxRetriesOpt,
    MissionArg,
    OverridesArg,
    fail,
    out,
)
from pipeline.cli.progress_bars import RichProgress
from pipeline.cli.summary import summary_table
from schemas.errors import PipelineError

app = typer.Typer()


@app.command()
def run(
    mission: MissionArg,
    overrides: OverridesArg = None,
    out_dir: Annotated[
        Path | None,
        typer.Option("--out", help="Run directory (default runs/<mission>/<config hash>/)."),
    ] = None,
    only: Annotated[
        str | None, typer.Option("--only", help="Run just this stage (rerun even if finished).")
    ] = None,
    from_: Annotated[
        str | None,
        typer.Option("--from", help="Rerun this stage and every stage after it."),
    ] = None,
    force: Annotated[
        bool, typer.Option("--force", help="Bundle even if validation fails its gate.")
    ] = False,
    executor: ExecutorOpt = "local",
    address: AddressOpt = None,
    storage: Annotated[
        str | None,
        typer.Option("--storage", help="Artifact root every node can reach (default runs/)."),
    ] = None,
    cpus_per_trial: CpusPerTrialOpt = None,
    max_retries: MaxRetriesOpt = None,
    override: Annotated[
        Path | None,
        typer.Option("--override", help="A mission override file (as `pipeline tune` writes)."),
    ] = None,
) -> None:
    """Run twin -> train -> validate -> bundle; finished stages with unchanged inputs are skipped.

    Several mission files, comma lists (train.learning_rate=1e-4,3e-4) or lists in the file
    make a sweep: every trial trains, one table lands in the sweep dir, the best one goes on.
    """
    from pipeline.cli.sweep import run_sweep_command, split_missions, storage_root, wants_sweep
    from pipeline.runner import default_run_dir, run_pipeline
    from schemas.loader import compose, load_mission

    try:
        if override is not None:
            from pipeline.tune.overrides import override_args

            overrides = [*override_args(override), *(overrides or [])]
        missions, overrides = split_missions(mission, overrides)
        ray_options = {"address": address, "cpus_per_trial": cpus_per_trial,
                       "max_retries": max_retries}
        if wants_sweep(missions, overrides, executor, ray_options):
            run_sweep_command(
                missions, overrides, executor=executor, out_dir=out_dir, storage=storage,
                force=force, only=only, from_=from_, ray_options=ray_options,
            )
            return
        config = load_mission(mission, overrides or ())
        composed = compose(mission, overrides or ())
        runs_root = storage_root(storage) if storage is not None else Path("runs")
        run_dir = out_dir if out_dir is not None else default_run_dir(config, runs_root)
        out.print(f"mission {config.name!r} -> {run_dir}", highlight=False)
        with RichProgress() as progress:
            results = run_pipeline(
                config,
                run_dir,
                only=only,
                from_=from_,
                force=force,
                progress=progress,
                composed=composed,
                reuse_siblings=out_dir is None,
            )
    except PipelineError as exc:
        fail(exc)
    if out_dir is None:
        latest = run_dir.parent / "latest"
        try:
            if latest.is_symlink() or not latest.exists():
                tmp = run_dir.parent / f".latest.{os.getpid()}"
                tmp.unlink(missing_ok=True)
                tmp.symlink_to(run_dir.name)
                os.replace(tmp, latest)
        except OSError:
            pass  # a convenience link only
    out.print(summary_table(results, run_dir))
