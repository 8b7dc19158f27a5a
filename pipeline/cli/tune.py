"""``pipeline tune MISSION [OVERRIDES]``: search training settings and reward weights (Optuna),
print the ranked trials, write the best as a mission override file (:mod:`pipeline.tune`)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from pipeline.cli.common import (
    AddressOpt,
    CpusPerTrialOpt,
    ExecutorOpt,
    MaxRetriesOpt,
    MissionArg,
    OverridesArg,
    err,
    fail,
    out,
    print_fitted,
)
from schemas.errors import ConfigError, PipelineError, Problem

app = typer.Typer()


def parse_budget(text: str | None) -> float | None:
    """``--budget "20 min"`` in seconds (a unit is required).

    Raises:
        ConfigError: not a time with a unit.
    """
    if text is None:
        return None
    from schemas.quantity import parse_quantity

    try:
        seconds = parse_quantity(text, "time")
    except Exception as exc:  # the quantity parser's own errors, said as an option problem
        raise ConfigError(
            [Problem("--budget", "", f'expected a time like "20 min" or "1 h", got {text!r}')]
        ) from exc
    if seconds <= 0:
        raise ConfigError([Problem("--budget", "", f"expected a positive time, got {text!r}")])
    return seconds


def _short(key: str) -> str:
    return key.removeprefix("train.")


def _value(v) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def _surv(agent, rule) -> str:
    if agent is None:
        return "-"
    if rule is None:
        return f"{100 * agent:.0f} %"
    return f"{100 * agent:.0f} % vs {100 * rule:.0f} %"


def _gate(passed, failed, checks) -> str:
    if checks is None:
        return "-"
    return "passed" if passed else f"FAILED {failed}/{checks}"


def ranked_table(results, best_number: int | None) -> Table:
    """The trials, best first: the screen's gate and survival vs rule, the full gate's (when
    confirmed), return, settings."""
    table = Table(title="trials, best first (full gate passed, then the screen: gate, failed "
                        "checks, survival vs the rule-based policy; then held-out return)",
                  title_justify="left")
    for name in ("#", "trial", "state", "screen", "screen survival", "full gate",
                 "full survival", "return", "ckpts", "time", "settings"):
        table.add_column(name, justify="left" if name in ("state", "screen", "full gate",
                                                          "settings") else "right",
                         no_wrap=name != "settings")
    for rank, r in enumerate(results, 1):
        ret = "-" if r.mean_return is None else f"{r.mean_return:.4g}"
        mark = " *" if r.number == best_number else ""
        state = r.state + (" (cached)" if r.cached else "")
        settings = ", ".join(f"{_short(k)}={_value(v)}" for k, v in r.values.items())
        table.add_row(str(rank), f"{r.number}{mark}", state,
                      _gate(r.screen_passed, r.screen_failed, r.screen_checks),
                      _surv(r.screen_agent, r.screen_rule),
                      _gate(r.gate_passed, r.failed_checks, r.checks),
                      _surv(r.agent_survival, r.rule_survival), ret,
                      str(r.checkpoints), f"{r.wall_s:.0f} s", settings)
    return table


@app.command()
def tune(
    mission: MissionArg,
    overrides: OverridesArg = None,
    trials: Annotated[
        int | None, typer.Option("--trials", min=1, help="Trials the study should have "
                                 "(default: tune.trials); a rerun resumes and continues.")
    ] = None,
    executor: ExecutorOpt = "local",
    budget: Annotated[
        str | None, typer.Option("--budget", help='Wall-clock budget, e.g. "30 min": '
                                 "no trial starts once only the confirmations' full validates "
                                 "fit in what is left.")
    ] = None,
    out_dir: Annotated[
        Path | None, typer.Option("--out", help="Tune dir (default runs/tune/<mission>/): the "
                                  "study, the trials' run dirs, the override file.")
    ] = None,
    address: AddressOpt = None,
    cpus_per_trial: CpusPerTrialOpt = None,
    max_retries: MaxRetriesOpt = None,
) -> None:
    """Search training settings and reward weights (Optuna TPE, median pruning on the held-out
    evaluation); rank trials on a validate screen (tune.screen), validate the best in full
    (tune.confirm), rank by the full gate, then the screen, then return; write the best trial
    as a mission override file for `pipeline check/run MISSION --override FILE`.

    OVERRIDES are fixed for every trial (e.g. train.timesteps=200000).
    """
    from pipeline.cli.progress_bars import RichProgress
    from pipeline.tune.study import run_study
    from schemas.loader import load_mission

    try:
        seconds = parse_budget(budget)
        config = load_mission(mission, overrides or ())
        where = out_dir if out_dir is not None else Path("runs") / "tune" / config.name
        out.print(f"tune {config.name!r} on {executor} -> {where}", highlight=False)
        ray_options = {"address": address, "cpus_per_trial": cpus_per_trial,
                       "max_retries": max_retries}
        with RichProgress() as progress:
            result = run_study(
                mission, overrides or (), where, trials=trials, executor=executor,
                budget_s=seconds, ray_options=ray_options, progress=progress, log=progress.log,
            )
    except PipelineError as exc:
        fail(exc)
    print_fitted(ranked_table(result.results, result.best.number if result.best else None))
    if result.budget_stopped:
        err.print(f"[yellow]note:[/] the budget stopped the study at {len(result.results)} "
                  "trials; the same command resumes it", highlight=False)
    best = result.best
    out.print(f"study {result.study_name} in {result.out_dir / 'study.db'}", highlight=False)
    verdict = ("passes the full gate" if best.gate_passed else "does not pass the full gate"
               if best.checks is not None else "was not validated in full: not a passing "
               "configuration")
    out.print(f"best: trial {best.number} {verdict}; override file {result.override_file}",
              highlight=False, soft_wrap=True)
    out.print(f"review it, then: pipeline check {mission} --override {result.override_file}",
              highlight=False, soft_wrap=True)
