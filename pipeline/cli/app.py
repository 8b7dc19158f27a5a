"""The ``pipeline`` command line (Typer). It parses and prints; the work lives in the stages.

Errors from the project print to stderr as one line per problem and exit non-zero; a traceback
appears only with ``--debug``.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from schemas.errors import PipelineError

app = typer.Typer(
    name="pipeline",
    help="Mission pipeline for RL agents on small satellites: check a mission file, build the "
    "twin, train, validate, bundle; decode downlink; replay.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
out = Console()
err = Console(stderr=True)
_state = {"debug": False}

MissionArg = Annotated[Path, typer.Argument(help="Mission YAML file, e.g. missions/lime.yaml.")]
OverridesArg = Annotated[
    list[str] | None,
    typer.Argument(help='Hydra overrides, e.g. battery.capacity="10 W*h" train.timesteps=50000.'),
]


@app.callback()
def _main(
    debug: Annotated[bool, typer.Option("--debug", help="Show tracebacks on errors.")] = False,
) -> None:
    _state["debug"] = debug


def fail(exc: PipelineError) -> None:
    """Print a project error to stderr and exit 2 (traceback only with --debug)."""
    if _state["debug"]:
        raise exc
    from schemas.errors import ConfigError

    if isinstance(exc, ConfigError):
        n = len(exc.problems)
        err.print(f"[bold red]error:[/] {n} problem{'s' if n != 1 else ''} found", highlight=False)
        for problem in exc.problems:
            err.print(f"  {problem}", highlight=False, markup=False, soft_wrap=True)
    else:
        err.print(f"[bold red]error:[/] {exc}", highlight=False, soft_wrap=True)
    raise typer.Exit(code=2)


@app.command()
def check(mission: MissionArg, overrides: OverridesArg = None) -> None:
    """Validate a mission file and print the resolved mission with units."""
    from pipeline.cli.show import mission_table
    from schemas.loader import load_mission

    try:
        config = load_mission(mission, overrides or ())
    except PipelineError as exc:
        fail(exc)
    out.print(mission_table(config, source=str(mission)))
    out.print(f"[green]ok[/] {mission}: mission {config.name!r} is valid")


def main() -> None:
    """Console-script entry point."""
    from pipeline import commands  # noqa: F401  (registers the other sub-commands)

    try:
        app()
    except PipelineError as exc:  # raised outside a command's own handler
        if _state["debug"]:
            raise
        err.print(f"error: {exc}", markup=False)
        sys.exit(2)


if __name__ == "__main__":  # python -m pipeline.cli.app: the sub-commands register on the app of
    from pipeline.cli.app import main as _main  # the imported module, not on this __main__ copy's

    _main()
