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

from schemas.errors import ConfigError, PipelineError

out = Console()
err = Console(stderr=True)


@dataclass
class CliState:
    """Options of the top-level ``pipeline`` command that the sub-commands read."""

    debug: bool = False


state = CliState()

MissionArg = Annotated[Path, typer.Argument(help="Mission YAML file, e.g. missions/lime.yaml.")]
OverridesArg = Annotated[
    list[str] | None,
    typer.Argument(help='Hydra overrides, e.g. battery.capacity="10 W*h" train.timesteps=50000.'),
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
