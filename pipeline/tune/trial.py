"""One trial of a study: its stages in its run dir, its measures, its pruning."""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pipeline.progress import Progress, TaskHandle
from pipeline.training import ranking
from pipeline.training.ranking import Standing
from schemas.mission import MissionConfig

#: The last stage a trial runs (the gate decides the ranking).
TRIAL_LAST_STAGE = "validate"


@dataclass
class TrialResult:
    """What one trial gave (a row of the ranked table)."""

    number: int
    state: str  # complete | pruned | failed
    values: dict[str, Any]
    run_dir: str = ""
    gate_passed: bool | None = None
    failed_checks: int | None = None
    checks: int | None = None
    agent_survival: float | None = None
    rule_survival: float | None = None
    mean_return: float | None = None
    checkpoints: int = 0
    wall_s: float = 0.0
    error: str = ""
    cached: bool = False
    overrides: list[str] = field(default_factory=list)

    @property
    def margin(self) -> float | None:
        if self.agent_survival is None or self.rule_survival is None:
            return None
        return self.agent_survival - self.rule_survival


def rank_key(r: TrialResult) -> tuple:
    """Sort key, best last: gate passed, fewest failed checks, survival vs rule, return (the
    ranking the validate stage gives a run's seeds: :mod:`pipeline.training.ranking`)."""
    return ranking.rank_key(Standing(r.state == "complete", r.gate_passed, r.failed_checks,
                                     r.checks, r.agent_survival, r.rule_survival, r.mean_return))


def objective(r: TrialResult) -> float:
    """The number TPE maximises: the ranking folded into one value (each failed check outweighs
    any survival margin and return)."""
    margin = max(-1.0, min(1.0, r.margin or 0.0))
    ret = math.tanh(r.mean_return or 0.0)
    return -2.0 * float(r.failed_checks or 0) + 0.5 * margin + 0.05 * ret


def measure(results: Sequence[Any], result: TrialResult) -> None:
    """Fill ``result`` from the stage results of a trial's run (train and validate)."""
    by = {r.name: r for r in results}
    train, validate = by.get("train"), by.get(TRIAL_LAST_STAGE)
    result.cached = all(r.status in ("cached", "reused") for r in results)
    if train is not None:
        metrics = train.summary.get("metrics", {})
        result.mean_return = metrics.get("mean_return")
        result.rule_survival = metrics.get("rule_based_survival")
        result.agent_survival = metrics.get("survival_rate")
    if validate is None or validate.out_dir is None:
        return
    report = json.loads((validate.out_dir / "report.json").read_text(encoding="utf-8"))
    standing = ranking.standing_from_report(report)
    result.gate_passed = standing.gate_passed
    result.checks = standing.checks
    result.failed_checks = standing.failed_checks
    if standing.agent_survival is not None:
        result.agent_survival = standing.agent_survival
        result.rule_survival = standing.rule_survival


class CheckpointReporter:
    """Reads a trial's new checkpoints (first seed) and reports each; says when to prune.

    Args:
        trial_dir: The trial's run dir.
        seed: The training seed whose checkpoints are reported.
        report: ``report(step, value) -> prune?``: step is the checkpoint's index, value its
            held-out survival rate plus a thousandth of tanh(mean return) as a tie-break.
    """

    def __init__(self, trial_dir: Path, seed: int, report: Callable[[int, float], bool]):
        self.trial_dir, self.seed, self.report = Path(trial_dir), seed, report
        self.seen: set[int] = set()

    def poll(self) -> bool:
        found = {}
        for pattern in (".train.partial-*", "train"):
            for meta in self.trial_dir.glob(f"{pattern}/checkpoints/seed-{self.seed}/ckpt-*.json"):
                found[int(meta.stem.split("-")[1])] = meta
        prune = False
        for step, timesteps in enumerate(sorted(found)):
            if timesteps in self.seen:
                continue
            try:
                ev = json.loads(found[timesteps].read_text(encoding="utf-8"))["evaluation"]
            except (OSError, KeyError, json.JSONDecodeError):
                continue  # being replaced by a rename: read it next time
            self.seen.add(timesteps)
            value = float(ev["survival_rate"]) + 1e-3 * math.tanh(float(ev["mean_return"]))
            prune = self.report(step, value) or prune
        return prune

    @property
    def count(self) -> int:
        return len(self.seen)


class PrunedError(Exception):
    """Raised from inside a local trial's training when the pruner stops it."""


class PruningProgress:
    """A :class:`pipeline.progress.Progress` that polls the reporter on every note (the train
    stage notes each checkpoint right after writing it) and raises :class:`PrunedError`."""

    def __init__(self, inner: Progress, reporter: CheckpointReporter):
        self.inner, self.reporter = inner, reporter

    def task(self, description: str, total: float | None) -> TaskHandle:
        return self.inner.task(description, total)

    def log(self, message: str) -> None:
        self.inner.log(message)
        if self.reporter.poll():
            raise PrunedError(f"pruned after {self.reporter.count} checkpoints")


def run_one(mission: MissionConfig, composed: dict[str, Any], trial_dir: Path,
            progress: Progress, stages: Sequence[Any] | None = None) -> list[Any]:
    """Run a trial's stages (twin, train, validate) into its run dir; returns the stage results.

    Args:
        stages: The pipeline's stages (default :func:`pipeline.stages.default_stages`); a trial
            runs those up to ``validate``.
    """
    from pipeline.runner import run_pipeline
    from pipeline.sweep.executors.worker import trial_stages

    _all, before, _after = trial_stages(stages, last=TRIAL_LAST_STAGE)
    return run_pipeline(mission, trial_dir, stages=before, composed=composed, progress=progress,
                        reuse_siblings=True)


def remote_trial(composed: dict[str, Any], trial_dir: str,
                 stages: Sequence[Any] | None = None) -> dict[str, Any]:
    """A Ray task's body: run the trial, return its measures (no Optuna on the worker)."""
    from pipeline.sweep.executors.worker import TRIAL_LOG, FileProgress

    started = time.time()
    result = TrialResult(number=-1, state="complete", values={}, run_dir=trial_dir)
    Path(trial_dir).mkdir(parents=True, exist_ok=True)
    try:
        mission = MissionConfig.model_validate(composed)
        measure(run_one(mission, composed, Path(trial_dir),
                        FileProgress(Path(trial_dir) / TRIAL_LOG), stages), result)
    except Exception as exc:  # a failing stage or a bug: the study goes on
        result.state, result.error = "failed", f"{type(exc).__name__}: {exc}"
    result.wall_s = time.time() - started
    return result.__dict__
