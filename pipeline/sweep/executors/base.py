"""The executor contract: where a sweep's trials run.

An executor takes the trials and the stages a trial runs, runs
:func:`pipeline.sweep.executors.worker.run_trial` on each (in this process, or as Ray tasks),
and returns one :class:`~pipeline.sweep.trial.TrialOutcome` per trial, whatever happened to it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

if TYPE_CHECKING:
    from pipeline.stages.base import Stage
    from pipeline.sweep.trial import Trial, TrialOutcome


class Executor(Protocol):
    """Runs trials and returns one outcome per trial, whatever happened to it."""

    def run_trials(
        self,
        trials: list[Trial],
        trials_root: Path,
        stages: Sequence[Stage],
        log: Callable[[str], None],
        run_id: str = "",
    ) -> list[TrialOutcome]: ...

    def describe(self) -> dict[str, Any]: ...
