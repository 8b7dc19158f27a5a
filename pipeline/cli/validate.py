"""``pipeline validate``: validate a trained policy (and optionally its flight bundle) by hand.

``pipeline run`` runs the validate stage inside the run dir; this command validates any policy
(a checkpoint, another run's best policy) into a directory of your choice, and with
``--bundle`` also compares the bundle's numpy policy with the torch policy on the validation
states. ``--parity-only`` skips everything else and reuses a finished validate dir's states.

``--robustness`` is the robustness profile (:data:`ROBUSTNESS_OVERRIDES`, applied before the
command line's overrides, which win): the survival episodes on native fast, native high and
Basilisk, and on the randomised twin. ``--agent`` flies an agent of another mission (a run
dir, train output or flight bundle) on this mission's twin, its observation and actions
mapped by name (:mod:`pipeline.validation.against`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from pipeline.cli.common import MissionArg, OverridesArg, fail, out
from pipeline.progress import NullProgress
from schemas.errors import PipelineError, StageError

app = typer.Typer()

#: The ``--robustness`` profile: every engine and the randomised twin, each gated against the
#: rule-based policy; Basilisk flies fewer, shorter episodes (its speed).
ROBUSTNESS_OVERRIDES = (
    "validate.engines=[native_fast,native_high,basilisk]",
    "validate.randomised_twin=true",
    "validate.survival_vs_rule=every_engine",
    "validate.engine_survival={basilisk:{episodes:3,duration:'1 day'}}",
)


@app.command()
def validate(
    mission: MissionArg,
    overrides: OverridesArg = None,
    policy: Annotated[
        Path | None,
        typer.Option(
            "--policy", help="Train output dir, best/ dir or checkpoint (default: the run dir's)."
        ),
    ] = None,
    bundle: Annotated[
        Path | None,
        typer.Option("--bundle", help="Flight bundle dir or archive to compare (numpy vs torch)."),
    ] = None,
    out_dir: Annotated[
        Path | None,
        typer.Option("--out", help="Report dir (default <run dir>/validate-cli/)."),
    ] = None,
    robustness: Annotated[
        bool,
        typer.Option(
            "--robustness",
            help="Fly the survival episodes on every engine and the randomised twin.",
        ),
    ] = False,
    agent: Annotated[
        Path | None,
        typer.Option(
            "--agent",
            help="An agent of another mission (run dir, train dir or bundle) to fly on this "
            "mission's twin, mapped by name.",
        ),
    ] = None,
    parity_only: Annotated[
        bool,
        typer.Option(
            "--parity-only", help="With --bundle: only the parity check, on the states of --out."
        ),
    ] = False,
) -> None:
    """Validate a policy: input-space plots, sanity cases, responsiveness, survival, gate."""
    from pipeline.runner import default_run_dir
    from schemas.loader import load_mission

    try:
        profile = ROBUSTNESS_OVERRIDES if robustness else ()
        config = load_mission(mission, [*profile, *(overrides or ())])
        run_dir = default_run_dir(config)
        if agent is not None:
            if policy is not None or bundle is not None or parity_only:
                raise StageError("--agent: not with --policy, --bundle or --parity-only")
            target = out_dir if out_dir is not None else run_dir / "validate-against"
            report = _validate_against(config, agent, target)
            _print_gate(report["gate"], target)
            if not report["gate"]["passed"]:
                raise typer.Exit(code=1)
            return
        policy_path = policy if policy is not None else run_dir / "train"
        target = out_dir if out_dir is not None else run_dir / "validate-cli"
        if parity_only:
            _parity_only(config, policy_path, bundle, target)
            return
        from pipeline.stages.validate import validate_policy
        from pipeline.training.trained import load_trained

        trained = load_trained(policy_path)
        exported = None
        if bundle is not None:
            from flight_bundle.bundle import load_bundle

            exported = load_bundle(bundle).policy
        out.print(f"validating {trained.path} -> {target}", highlight=False)
        report = validate_policy(
            config, trained, target, policy_label=str(trained.path), exported=exported,
            progress=_Printer(),
        )
    except PipelineError as exc:
        fail(exc)
    _print_gate(report["gate"], target)
    par = report.get("parity", {})
    if "max_abs_difference" in par:
        out.print(f"parity: largest probability difference {par['max_abs_difference']:.3g}")
    if not report["gate"]["passed"]:
        raise typer.Exit(code=1)


class _Printer(NullProgress):
    """No bars; the notes print on stdout."""

    def log(self, message: str) -> None:
        out.print(message, highlight=False, markup=False)


def _print_gate(gate: dict, target: Path) -> None:
    verdict = "[green]passed[/]" if gate["passed"] else "[bold red]FAILED[/]"
    out.print(f"gate {verdict}; report: {target / 'report.md'}")
    for reason in gate["reasons"]:
        out.print(f"  - {reason}", highlight=False, markup=False)


def load_agent(path: Path):
    """``(policy, trained_on)`` from a flight bundle (dir or archive), a run dir (its
    ``train/``), a train output dir, a ``best/`` dir or a checkpoint."""
    from pipeline.training.trained import load_trained

    path = Path(path)
    from flight_bundle.bundle import ARCHIVE_SUFFIX, load_bundle
    from schemas.bundle import MANIFEST

    if path.name.endswith(ARCHIVE_SUFFIX) or (path / MANIFEST).is_file():
        bundle = load_bundle(path)
        return bundle, bundle.manifest.mission
    if (path / "train").is_dir():
        path = path / "train"
    trained = load_trained(path)
    return trained, str(trained.meta.get("mission_name", trained.path))


def _validate_against(config, agent: Path, target: Path) -> dict:
    from pipeline.stages.validate import validate_policy
    from pipeline.validation.against import map_onto

    policy, trained_on = load_agent(agent)
    mapped = map_onto(config, policy, trained_on=trained_on)
    out.print(f"validating the {trained_on} agent {agent} on {config.name}'s twin -> {target}",
              highlight=False)
    return validate_policy(
        mapped.mission, mapped.policy, target, policy_label=str(agent), against=mapped.info,
        progress=_Printer(),
    )


def _parity_only(config, policy_path: Path, bundle: Path | None, target: Path) -> None:
    from pipeline.validation.parity import check_bundle

    if bundle is None:
        raise StageError("--parity-only: give the bundle to compare with --bundle PATH")
    result = check_bundle(bundle, policy_path, target, config.validate_settings.parity_tolerance)
    verdict = "[green]ok[/]" if result["passed"] else "[bold red]FAILED[/]"
    out.print(
        f"parity {verdict}: largest probability difference {result['max_abs_difference']:.3g} "
        f"over {result['states']} states (tolerance {result['tolerance']:.3g})"
    )
    if not result["passed"]:
        raise typer.Exit(code=1)
