"""``pipeline ops serve`` and ``pipeline ops operator add``: the operator console's commands.

* ``pipeline ops serve MISSION --bundle B [--validate DIR] [--keys DIR] [--key K]``: the local
  web console over the ledger (127.0.0.1 unless ``--host``).
* ``pipeline ops operator add MISSION NAME``: store an operator's password (argon2 hash) in the
  ledger; the password is asked twice, or read from stdin with ``--password-stdin``.

:data:`app` contributes ``serve`` to the ``ops`` group and :data:`operator_app` is the
``operator`` sub-group; :mod:`pipeline.cli.ops` adds both.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

from pipeline.cli.common import MissionArg, fail, out
from schemas.errors import PipelineError

app = typer.Typer(add_completion=False)
operator_app = typer.Typer(name="operator", help="Operators who may sign in to the console.",
                           no_args_is_help=True, add_completion=False)

OpsOpt = Annotated[Path | None, typer.Option(
    "--ops", help="Ops directory (default runs/<mission>/ops): the SQLite ledger, the uplink.")]
DbOpt = Annotated[str | None, typer.Option(
    "--db", help="Database URL; default the ops directory's SQLite file or $CUBESAT_LEDGER_URL.")]


def _ledger(mission_path: Path, ops: Path | None, db_url: str | None):
    from pipeline.ops.ledger import Ledger
    from schemas.loader import load_mission

    mission = load_mission(mission_path, ())
    # the same default as pipeline.cli.ops (not imported: the ops module adds this one)
    ops_dir = ops if ops is not None else Path("runs") / mission.name / "ops"
    return mission, ops_dir, Ledger.open(ops_dir, db_url)


@app.command()
def serve(
    mission: MissionArg,
    bundle: Annotated[Path, typer.Option("--bundle", help="The flying bundle (dir or archive).")],
    validate: Annotated[Path | None, typer.Option(
        "--validate", help="The validate stage's output (report.json and its plots).")] = None,
    keys: Annotated[Path, typer.Option(
        "--keys", help="Key directory holding operators/NAME.secret (approval keys).")] = Path(
        "keys"),
    key: Annotated[Path | None, typer.Option(
        "--key", help="The mission's update key (signs promote/demote); without it they are "
                      "refused.")] = None,
    uplink: Annotated[Path | None, typer.Option(
        "--uplink", help="Where signed drop-ins go (default <ops dir>/uplink).")] = None,
    approval_expiry: Annotated[float, typer.Option(
        "--approval-expiry", help="[s] Approval lifetime after its decision (mission time).",
        min=1.0)] = 3600.0,
    host: Annotated[str, typer.Option(
        "--host", help="Bind address (127.0.0.1: this machine only).")] = "127.0.0.1",
    port: Annotated[int, typer.Option("--port", help="TCP port.", min=1, max=65535)] = 8470,
    ops: OpsOpt = None,
    db_url: DbOpt = None,
) -> None:
    """Serve the operator console (pending recommendations, actions, the bundle in flight)."""
    from pipeline.ops.console.app import create_app
    from pipeline.ops.console.settings import ConsoleSettings, session_secret
    from pipeline.signing import OPERATORS_DIR

    try:
        config, ops_dir, ledger = _ledger(mission, ops, db_url)
        settings = ConsoleSettings(
            mission=config, ledger_url=ledger.url, bundle=bundle,
            uplink_dir=uplink or ops_dir / "uplink", operator_keys=keys / OPERATORS_DIR,
            session_secret=session_secret(ops_dir), update_key=key, validate_dir=validate,
            approval_expiry_s=approval_expiry, host=host, port=port)
        web = create_app(settings, ledger=ledger)
    except PipelineError as exc:
        fail(exc)
    import uvicorn

    out.print(f"console for {config.name} at http://{host}:{port}/ (ledger {ops_dir}); "
              "Ctrl-C stops it", highlight=False)
    uvicorn.run(web, host=host, port=port, log_level="info", access_log=False)


@operator_app.command("add")
def operator_add(
    mission: MissionArg,
    name: Annotated[str, typer.Argument(help="Operator name (lower case, e.g. 'ana').")],
    password_stdin: Annotated[bool, typer.Option(
        "--password-stdin", help="Read the password from the first line of stdin.")] = False,
    replace: Annotated[bool, typer.Option("--replace", help="Replace an existing password.")
                       ] = False,
    ops: OpsOpt = None,
    db_url: DbOpt = None,
) -> None:
    """Add an operator (or replace their password): only an argon2 hash is stored."""
    from pipeline.ops.console.auth import check_name, hash_password

    try:
        check_name(name)
        if password_stdin:
            password = sys.stdin.readline().rstrip("\n")
        else:
            password = typer.prompt(f"password for {name}", hide_input=True,
                                    confirmation_prompt=True)
        hashed = hash_password(password)
        _, ops_dir, ledger = _ledger(mission, ops, db_url)
        ledger.add_operator(name, hashed, replace=replace)
    except PipelineError as exc:
        fail(exc)
    out.print(f"[green]ok[/] operator {name} {'updated' if replace else 'added'} "
              f"(ledger in {ops_dir})", highlight=False)
