"""The sweep driver: run every trial through an executor, save the table, finish the best trial.

On top of the sweep package: it takes trials from :mod:`pipeline.sweep.expand`, hands them to an
executor (:mod:`pipeline.sweep.executors`), tabulates the outcomes (:mod:`pipeline.sweep.table`)
and runs the stages after ``train`` for the best trial in its own run dir.
"""

from __future__ import annotations

import json
import os
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from pipeline.progress import Progress
from pipeline.rundir import write_json_atomic
from pipeline.runner import StageResult, run_pipeline
from pipeline.sweep.compare import compare_algorithms, is_algorithm_sweep
from pipeline.sweep.executors import worker
from pipeline.sweep.executors.base import Executor
from pipeline.sweep.table import (
    TABLE_CSV,
    Row,
    best_row,
    describe,
    make_row,
    validation_pass_rate,
    write_table,
)
from pipeline.sweep.trial import TRIALS_DIR, Trial, TrialOutcome
from schemas.errors import PipelineError, StageError

if TYPE_CHECKING:
    from pipeline.stages.base import Stage


@dataclass
class SweepResult:
    """A finished sweep: its dir, the table rows, the best row and the best trial's stages."""

    sweep_dir: Path
    rows: list[Row]
    best: Row | None
    best_stages: list[StageResult] = field(default_factory=list)


def run_sweep(
    trials: Sequence[Trial],
    executor: Executor,
    sweep_dir: Path,
    *,
    force: bool = False,
    log: Callable[[str], None] = lambda _msg: None,
    finish_best: bool = True,
    progress: Progress | None = None,
    stages: Sequence[Stage] | None = None,
) -> SweepResult:
    """Run every trial through an executor, tabulate, then validate and bundle the best.

    Args:
        trials: From :func:`expand`.
        executor: A :class:`pipeline.sweep.executors.base.Executor`.
        sweep_dir: Where the table and the trials' run dirs go (on the shared storage).
        force: ``--force`` for the best trial's bundle gate.
        log: One-line notes (trial finished, retried, failed).
        finish_best: Run the stages after ``train`` for the best trial.
        progress: Progress for the best trial's remaining stages.
        stages: The stages (default: :data:`pipeline.stages.STAGES`); trials run those up to
            ``train``.

    Returns:
        The :class:`SweepResult`; the table is saved in ``sweep_dir`` either way.

    Raises:
        StageError: no trial finished (the table, with every error, is saved first), or the
            best trial's validate or bundle stage failed.
    """
    sweep_dir = Path(sweep_dir).absolute()
    (sweep_dir / TRIALS_DIR).mkdir(parents=True, exist_ok=True)
    plan = [
        {"trial_id": t.trial_id, "source": t.source, "settings": t.settings} for t in trials
    ]
    extra = {"executor": executor.describe(), "started": time.strftime("%Y-%m-%dT%H:%M:%S"),
             "plan": plan}
    write_json_atomic(sweep_dir / "plan.json", json.loads(json.dumps(extra, default=str)))
    all_stages, before, _after = worker.trial_stages(stages)
    run_id = uuid.uuid4().hex[:12]
    outcomes = executor.run_trials(list(trials), sweep_dir / TRIALS_DIR, before, log, run_id)
    by_id = {o.trial_id: o for o in outcomes}
    rows = []
    for t in trials:
        outcome = by_id.get(t.trial_id) or TrialOutcome(
            trial_id=t.trial_id, status="failed", run_dir="", error="executor lost the trial"
        )
        rows.append(make_row(t, outcome))
    best = best_row(rows)
    if best is not None:
        best.best = True
    write_table(sweep_dir, rows, extra)
    if best is None:
        raise StageError(
            f"sweep {sweep_dir}: none of {len(rows)} trials finished; see "
            f"{sweep_dir / TABLE_CSV} for each trial's error"
        )
    result = SweepResult(sweep_dir=sweep_dir, rows=rows, best=best)
    _link(sweep_dir / "best", Path(best.run_dir))
    if is_algorithm_sweep(trials):  # one row per algorithm: gate, survival, bundle, cycle
        compare_algorithms(trials, rows, all_stages, sweep_dir, log)
    if finish_best and len(all_stages) > len(before):
        trial = next(t for t in trials if t.trial_id == best.trial_id)
        log(f"best trial {best.trial_id}: {describe(best)}; validating and bundling")
        try:
            result.best_stages = run_pipeline(
                trial.mission, Path(best.run_dir), force=force, progress=progress,
                stages=all_stages, composed=trial.composed,
            )
        except PipelineError:
            write_table(sweep_dir, rows, extra)
            raise
        validate = next((r for r in result.best_stages if r.name == "validate"), None)
        if validate is not None:
            best.validation_pass_rate = validation_pass_rate(validate.summary)
        write_table(sweep_dir, rows, extra)
    return result


def _link(link: Path, target: Path) -> None:
    try:
        tmp = link.with_name(f".{link.name}.{os.getpid()}")
        tmp.unlink(missing_ok=True)
        tmp.symlink_to(os.path.relpath(target, link.parent))
        os.replace(tmp, link)
    except OSError:
        pass  # a convenience link only
