"""``pipeline run`` for sweeps and executors: parse, call :mod:`pipeline.sweep.driver`, print.

:mod:`pipeline.cli.run` hands over here when the command is a sweep (several mission files, a
comma list, a list where one value is expected) or asks for ``--executor ray``; a single plain
run on the local executor stays on the runner's own path.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from pipeline.cli.common import err, out
from schemas.errors import ConfigError, Problem

MISSION_SUFFIXES = (".yaml", ".yml")
#: ``scheme://`` (or ``scheme:/`` once a path type has folded the slashes).
URI = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]+:/")


def split_missions(first: Path, rest: list[str] | None) -> tuple[list[Path], list[str]]:
    """Mission files and overrides from ``pipeline run MISSION [MISSION...] [OVERRIDES...]``.

    An argument without ``=`` that ends in ``.yaml``/``.yml`` is another mission file (so a shell
    glob such as ``missions/*.yaml`` works); anything else is an override.
    """
    missions, overrides = [Path(first)], []
    for arg in rest or []:
        if "=" not in arg and arg.endswith(MISSION_SUFFIXES):
            missions.append(Path(arg))
        else:
            overrides.append(arg)
    return missions, overrides


def storage_root(storage: Path | str | None) -> Path:
    """The directory every node writes artifacts under (default ``runs``), made absolute.

    Raises:
        ConfigError: an object-store URI (mount it and pass the mount path).
    """
    if storage is None:
        return Path("runs").absolute()
    text = str(storage)
    if URI.match(text):
        raise ConfigError(
            [
                Problem(
                    "--storage", "", f"expected a directory every node can reach, got the URI "
                    f"{text!r}; the run dirs rely on POSIX renames and locks, so object stores "
                    "are not written directly; hint: mount it on every node (s3fs, gcsfuse, NFS) "
                    "and pass the mount path",
                )
            ]
        )
    return Path(text).expanduser().absolute()


def wants_sweep(
    missions: list[Path], overrides: list[str], executor: str, ray_options: dict[str, Any]
) -> bool:
    """Whether this command is a sweep (or runs on Ray): see the module docstring.

    Raises:
        ConfigError: an unknown executor, or Ray options given to the local executor.
    """
    from pipeline.sweep.executors import EXECUTORS
    from pipeline.sweep.expand import file_axes, split_overrides
    from schemas.loader import compose

    if executor not in EXECUTORS:
        raise ConfigError(
            [Problem("--executor", "", f"expected one of {', '.join(EXECUTORS)}, got {executor!r}")]
        )
    given = sorted(f"--{k.replace('_', '-')}" for k, v in ray_options.items() if v is not None)
    if executor == "local" and given:
        raise ConfigError(
            [Problem("--executor local", "", f"{', '.join(given)} need --executor ray")]
        )
    if executor != "local" or len(missions) > 1:
        return True
    plain, sweeps = split_overrides(overrides)
    if sweeps:
        return True
    return bool(file_axes(compose(missions[0], plain)))


def run_sweep_command(
    missions: list[Path],
    overrides: list[str],
    *,
    executor: str,
    out_dir: Path | None,
    storage: Path | None,
    force: bool,
    only: str | None,
    from_: str | None,
    ray_options: dict[str, Any],
) -> None:
    """Expand, run every trial on the executor, save and print the table, finish the best.

    Raises:
        PipelineError: a bad mission or override, an executor that cannot start, no trial that
            finished, or a failing validate/bundle stage of the best trial.
    """
    from pipeline.cli.progress_bars import RichProgress
    from pipeline.cli.summary import summary_table, sweep_table
    from pipeline.sweep.driver import run_sweep
    from pipeline.sweep.executors import make_executor
    from pipeline.sweep.expand import expand, sweep_hash
    from pipeline.sweep.table import TABLE_CSV

    if only is not None or from_ is not None:
        raise ConfigError(
            [Problem("--only/--from", "", "run part of one trial's run dir instead: "
                     "pipeline run <its mission.yaml> --out <sweep>/trials/<trial id> --only ...")]
        )
    root = storage_root(storage)
    trials = expand(missions, overrides)
    runner = make_executor(executor, **(ray_options if executor == "ray" else {}))
    sweep_dir = out_dir.absolute() if out_dir is not None else root / "sweeps" / sweep_hash(trials)
    out.print(
        f"sweep of {len(trials)} trial{'s' if len(trials) != 1 else ''} on {executor} -> "
        f"{sweep_dir}",
        highlight=False,
    )
    with RichProgress() as progress:
        result = run_sweep(trials, runner, sweep_dir, force=force, log=progress.log,
                           progress=progress)
    out.print(sweep_table(result.rows, sweep_dir))
    out.print(f"table: {sweep_dir / TABLE_CSV}", highlight=False)
    if result.best_stages:
        out.print(summary_table(result.best_stages, Path(result.best.run_dir)))
    failed = [r for r in result.rows if r.status != "done"]
    if failed:
        err.print(
            f"[yellow]warning:[/] {len(failed)} of {len(result.rows)} trials failed; see "
            f"{sweep_dir / TABLE_CSV}",
            highlight=False,
        )
