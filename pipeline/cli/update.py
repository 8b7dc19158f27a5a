"""``pipeline keygen`` and ``pipeline update make``: the ground side of drop-in updates.

The CLI parses and prints; the work is in :mod:`pipeline.signing`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from pipeline.cli.common import fail, out
from schemas.errors import PipelineError

#: ``pipeline keygen`` (a top-level command); ``pipeline update make`` is on :data:`update_app`.
app = typer.Typer()

update_app = typer.Typer(
    name="update",
    help="Build signed drop-in updates for a flying bundle.",
    no_args_is_help=True,
    add_completion=False,
)


@app.command()
def keygen(
    out_dir: Annotated[Path, typer.Option("--out", help="Directory for the key pair.")],
    force: Annotated[bool, typer.Option("--force", help="Replace an existing key.")] = False,
    operator: Annotated[str | None, typer.Option(
        "--operator", help="Make operator NAME's approval key (in DIR/operators/) instead of "
                           "the mission's update key.")] = None,
) -> None:
    """Make an Ed25519 key pair for signing updates (the bundle stage embeds the public half)."""
    from pipeline.signing import OPERATORS_DIR, SECRET_FILE, operator_keygen
    from pipeline.signing import keygen as make_key

    try:
        if operator is not None:
            pub = operator_keygen(out_dir, operator, overwrite=force)
        else:
            pub = make_key(out_dir, overwrite=force)
    except PipelineError as exc:
        fail(exc)
    if operator is not None:
        where = out_dir / OPERATORS_DIR
        out.print(f"[green]ok[/] operator {operator!r} key {pub.key_id}: secret "
                  f"{where / (operator + '.secret')} (mode 0600, the console signs this "
                  f"operator's approvals with it), public {where / (operator + '.json')} (the "
                  "next bundle lists it; a flying one needs a config update)", highlight=False)
        return
    out.print(f"[green]ok[/] key {pub.key_id}: secret {out_dir / SECRET_FILE} (mode 0600, keep "
              f"it on the ground), public {out_dir / 'update_key.json'}", highlight=False)


@update_app.command("make")
def make(
    kind: Annotated[str, typer.Argument(help="policy, translator, config, hook or approval.")],
    files: Annotated[list[Path], typer.Argument(
        help="policy: policy.npz policy.json; translator: translator.json; config: "
             "runtime_config.json; hook: hook.py; approval: approvals.json (signed with an "
             "operator's key).")],
    bundle: Annotated[Path, typer.Option("--bundle", help="The flying bundle (dir or archive).")],
    key: Annotated[Path, typer.Option("--key", help="Secret key file or key directory.")],
    out_dir: Annotated[Path, typer.Option("--out", help="Update directory to write.")],
    version: Annotated[int | None, typer.Option(
        "--version", help="Update version (default: UNIX time in seconds).")] = None,
    description: Annotated[str, typer.Option("--description", help="One line.")] = "",
) -> None:
    """Build a signed update directory ready to drop into the exchange directory."""
    from pipeline.signing import make_update

    try:
        manifest = make_update(kind, files, bundle=bundle, key=key, out_dir=out_dir,
                               version=version, description=description)
    except PipelineError as exc:
        fail(exc)
    out.print(
        f"[green]ok[/] {manifest.kind} update v{manifest.version} for mission "
        f"{manifest.mission!r} (bundle {manifest.bundle_id[:16]}), signed by "
        f"{manifest.key_id}: {out_dir}", highlight=False,
    )
