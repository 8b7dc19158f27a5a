"""The local executor: trials one after another in this process (the default; no Ray)."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pipeline.sweep.executors.worker import run_trial

if TYPE_CHECKING:
    from pipeline.stages.base import Stage
    from pipeline.sweep.trial import Trial, TrialOutcome


class LocalExecutor:
    """Run each trial in turn, in this process.

    A killed ``pipeline run`` is resumed by running the same command again: finished trials
    are cached and a half-trained one continues from its checkpoints.
    """

    def describe(self) -> dict[str, Any]:
        return {"kind": "local"}

    def run_trials(
        self,
        trials: list[Trial],
        trials_root: Path,
        stages: Sequence[Stage],
        log: Callable[[str], None],
        run_id: str = "",
    ) -> list[TrialOutcome]:
        outcomes = []
        for i, trial in enumerate(trials, 1):
            log(f"trial {trial.trial_id} ({i}/{len(trials)}): running")
            t0 = time.time()
            outcome = run_trial(trial, trials_root, stages, run_id)
            log(_note(outcome, time.time() - t0))
            outcomes.append(outcome)
        return outcomes


def _note(outcome: TrialOutcome, seconds: float) -> str:
    what = outcome.status if not outcome.error else f"{outcome.status}: {outcome.error}"
    return f"trial {outcome.trial_id}: {what} ({seconds:.1f} s, attempt {outcome.attempts})"
