"""The worker side of a sweep: the one function every executor runs per trial.

:func:`run_trial` is self-contained: it needs only the trial (a resolved mission) and the path
of the trials dir on the shared storage. Everything it writes lands there (the trial's run dir,
``attempts.jsonl``, ``trial.log``), so a retry on another node picks up the checkpoints that the
killed attempt left, and nothing depends on a worker's local disk surviving.
"""

from __future__ import annotations

import json
import os
import socket
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pipeline.runner import run_pipeline
from pipeline.stages import default_stages
from pipeline.sweep.trial import TRIAL_LAST_STAGE, Trial, TrialOutcome
from schemas.errors import ConfigError, PipelineError, StageError
from schemas.mission import MissionConfig

if TYPE_CHECKING:
    from pipeline.stages.base import Stage

ATTEMPTS = "attempts.jsonl"
TRIAL_LOG = "trial.log"


def trial_stages(
    stages: Sequence[Stage] | None = None, last: str | None = None
) -> tuple[list[Stage], list[Stage], list[Stage]]:
    """Split the stages into those a trial runs (up to ``train``) and those after it.

    Returns:
        ``(all stages, trial stages, stages after)``; when there is no ``train`` stage, a
        trial runs them all.
    """
    last = last or TRIAL_LAST_STAGE
    stages = list(stages) if stages is not None else default_stages()
    names = [s.name for s in stages]
    cut = names.index(last) + 1 if last in names else len(stages)
    return stages, stages[:cut], stages[cut:]


class FileProgress:
    """A :class:`pipeline.progress.Progress` that appends one-line notes to the trial log."""

    def __init__(self, path: Path):
        self.path = path

    def task(self, description: str, total: float | None) -> _FileTask:
        self.log(f"{description}: started (total {total})")
        return _FileTask(self, description, total)

    def log(self, message: str) -> None:
        stamp = time.strftime("%H:%M:%S")
        with self.path.open("a", encoding="utf-8") as f:
            f.write(f"{stamp} {message}\n")


class _FileTask:
    def __init__(self, progress: FileProgress, description: str, total: float | None):
        self._p, self._d, self._total, self._done = progress, description, total, 0.0

    def advance(self, amount: float = 1.0) -> None:
        self._done += amount

    def update(self, completed: float, total: float | None = None) -> None:
        self._done = completed
        self._total = total if total is not None else self._total

    def done(self) -> None:
        self._p.log(f"{self._d}: done ({self._done:g}/{self._total})")


def read_attempts(trial_dir: Path, run_id: str | None = None) -> list[dict[str, Any]]:
    """Attempts at a trial (pid, host, start time, sweep run id), oldest first.

    Args:
        trial_dir: The trial's run dir.
        run_id: Only the attempts of this sweep run (None: all of them).
    """
    path = Path(trial_dir) / ATTEMPTS
    if not path.exists():
        return []
    out = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            record = json.loads(line)
        except json.JSONDecodeError:
            continue  # a line cut by a kill mid-write
        if run_id is None or record.get("run") == run_id:
            out.append(record)
    return out


def worker_mission(trial: Trial) -> MissionConfig:
    """The trial's mission validated by this process's schema (from the composed mission).

    The driver's resolved model is not reused: if a node's code differs from the driver's,
    the mission is checked against the code that will run it, and a mismatch is an error here
    rather than an attribute missing deep inside a stage.

    Raises:
        ConfigError: the composed mission does not validate on this node.
    """
    from pydantic import ValidationError

    from schemas.loader import format_validation_error

    try:
        return MissionConfig.model_validate(trial.composed)
    except ValidationError as exc:
        raise ConfigError(
            format_validation_error(exc, f"{trial.source} (trial {trial.trial_id}, on this node)")
        ) from exc


def run_trial(
    trial: Trial, trials_root: str | Path, stages: Sequence[Stage] | None, run_id: str = ""
) -> TrialOutcome:
    """Run one trial's stages into ``<trials_root>/<trial id>/`` and report what happened.

    A project error (bad config, a stage that failed) becomes a ``failed`` outcome, not an
    exception, so retrying is left to what a retry can fix: a killed worker or a lost node.

    Args:
        trial: The trial.
        trials_root: The trials dir on the shared storage (absolute on a cluster).
        stages: The stages to run (default: :data:`pipeline.stages.STAGES` up to ``train``).
        run_id: The sweep run this attempt belongs to (attempts and wall time count per run).
    """
    trial_dir = Path(trials_root) / trial.trial_id
    trial_dir.mkdir(parents=True, exist_ok=True)
    node = f"{socket.gethostname()}:{os.getpid()}"
    started = time.time()
    with (trial_dir / ATTEMPTS).open("a", encoding="utf-8") as f:
        record = {"pid": os.getpid(), "host": socket.gethostname(), "t": started, "run": run_id}
        f.write(json.dumps(record) + "\n")
    attempts = read_attempts(trial_dir, run_id)
    first = min((a.get("t", started) for a in attempts), default=started)
    progress = FileProgress(trial_dir / TRIAL_LOG)
    progress.log(f"attempt {len(attempts)} on {node}")
    if stages is None:
        _all, stages, _after = trial_stages()
    outcome = TrialOutcome(
        trial_id=trial.trial_id, status="done", run_dir=str(trial_dir), attempts=len(attempts),
        node=node,
    )
    try:
        results = run_pipeline(
            worker_mission(trial), trial_dir, stages=stages, composed=trial.composed,
            progress=progress, reuse_siblings=True,
        )
    except PipelineError as exc:
        outcome.status, outcome.error = "failed", str(exc)
        progress.log(f"failed: {exc}")
    except Exception as exc:  # a bug in a stage: record it; the sweep goes on
        outcome.status, outcome.error = "failed", f"{type(exc).__name__}: {exc}"
        progress.log(f"failed: {outcome.error}")
    else:
        outcome.stages = [
            {"name": r.name, "status": r.status, "duration_s": r.duration_s,
             "summary": r.summary, "note": r.note}
            for r in results
        ]
        skipped = [r.name for r in results if r.status == "skipped"]
        if skipped:
            outcome.status = "failed"
            outcome.error = StageError(
                f"trial {trial.trial_id}: stages not run: {', '.join(skipped)}"
            ).args[0]
        progress.log(f"finished: {outcome.status}")
    outcome.wall_s = time.time() - first
    return outcome
