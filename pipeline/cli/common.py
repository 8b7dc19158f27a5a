"""What every command module shares: the consoles, the argument types and :func:`fail`.

A leaf: the command modules import it, and :mod:`pipeline.cli.app` (which assembles them) sets
:data:`state` from the ``--debug`` option.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, NoReturn

import typer
from rich.console import Console
from rich.measure import Measurement

from schemas.errors import ConfigError, PipelineError

out = Console()
err = Console(stderr=True)


@dataclass
class CliState:
    """Options of the top-level ``pipeline`` command that the sub-commands read."""

    debug: bool = False


state = CliState()

#: Widest a piped table is drawn; longer values fold inside their cell.
MAX_PIPED_WIDTH = 160


def print_fitted(renderable, console: Console = out) -> None:
    """Print a table as wide as its content when piped (up to :data:`MAX_PIPED_WIDTH`), not
    folded at the default 80 columns; on a terminal, at the terminal's width."""
    if console.is_terminal:
        console.print(renderable)
        return
    width = Measurement.get(console, console.options.update(width=10_000), renderable).maximum
    Console(file=console.file, width=min(MAX_PIPED_WIDTH, max(80, width)), no_color=True,
            highlight=False).print(renderable)

MissionArg = Annotated[Path, typer.Argument(help="Mission YAML file, e.g. missions/lime.yaml.")]
OverridesArg = Annotated[
    list[str] | None,
    typer.Argument(help='Hydra overrides, e.g. battery.capacity="10 W*h" train.timesteps=50000.'),
]
# Where trials run (`pipeline run`, `pipeline tune`): the executor and the Ray cluster's options.
ExecutorOpt = Annotated[
    str, typer.Option("--executor", help="Where trials run: local (default) or ray.")
]
AddressOpt = Annotated[
    str | None, typer.Option("--address", help="Ray cluster to join (default: start one).")
]
CpusPerTrialOpt = Annotated[
    float | None, typer.Option("--cpus-per-trial", help="Ray CPUs per trial (default 1).")
]
MaxRetriesOpt = Annotated[
    int | None, typer.Option("--max-retries", help="Ray retries of a killed trial (3).")
]


def fail(exc: PipelineError) -> NoReturn:
    """Print a project error to stderr and exit 2 (traceback only with --debug)."""
    if state.debug:
        raise exc
    if isinstance(exc, ConfigError):
        n = len(exc.problems)
        err.print(f"[bold red]error:[/] {n} problem{'s' if n != 1 else ''} found", highlight=False)
        for problem in exc.problems:
            err.print(f"  {problem}", highlight=False, markup=False, soft_wrap=True)
    else:
        err.print(f"[bold red]error:[/] {exc}", highlight=False, soft_wrap=True)
    raise typer.Exit(code=2)
