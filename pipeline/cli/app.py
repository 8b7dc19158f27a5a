"""The ``pipeline`` command line (Typer). It parses and prints; the work lives in the stages.

Each command group is its own ``typer.Typer()`` in its own module; this module adds them in
the order ``pipeline --help`` lists them. A sub-app added without a name contributes its
commands at the top level (``pipeline run``); one added with a name is a group
(``pipeline downlink decode``).

Errors from the project print to stderr as one line per problem and exit non-zero; a traceback
appears only with ``--debug``.
"""

from __future__ import annotations

import sys
from typing import Annotated

import typer

from pipeline.cli import baselines, beacons, check, downlink, flight, ops, run, update, validate
from pipeline.cli import tune as tune_cli
from pipeline.cli.common import err, state
from schemas.errors import PipelineError

app = typer.Typer(
    name="pipeline",
    help="Mission pipeline for RL agents on small satellites: check a mission file, build the "
    "twin, train, validate, bundle; decode downlink; replay.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
app.add_typer(check.app)  # check
app.add_typer(validate.app)  # validate
app.add_typer(run.app)  # run
app.add_typer(tune_cli.app)  # tune
app.add_typer(update.app)  # keygen
app.add_typer(flight.app)  # telemetry, emulate
app.add_typer(baselines.app)  # baselines
app.add_typer(downlink.app)  # replay
app.add_typer(update.update_app, name="update")  # update make
app.add_typer(downlink.downlink_app, name="downlink")  # downlink decode|report|plot|compare
app.add_typer(ops.app, name="ops")  # ops ingest|status|pending|review|promote|demote|audit
app.add_typer(beacons.app, name="beacons")  # beacons decode


@app.callback()
def _main(
    debug: Annotated[bool, typer.Option("--debug", help="Show tracebacks on errors.")] = False,
) -> None:
    state.debug = debug


def main() -> None:
    """Console-script entry point."""
    try:
        app()
    except PipelineError as exc:  # raised outside a command's own handler
        if state.debug:
            raise
        err.print(f"error: {exc}", markup=False)
        sys.exit(2)

