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
    screen_passed: bool | None = None
    screen_failed: int | None = None
    screen_checks: int | None = None
    screen_agent: float | None = None
    screen_rule: float | None = None
    screen_s: float | None = None
    validate_s: float | None = None

    # The gate fields (gate_passed .. rule_survival) are the FULL validate stage's, None until
    # it ran; the screen_* fields are the screen's. A study without a screen ranks on the full.
    # Flat fields because tune.json and the CLI table read them; the rankings read Standings.

    @property
    def screened(self) -> bool:
        return self.screen_checks is not None

    @property
    def full(self) -> Standing:
        """The full validate stage's standing."""
        return Standing(self.state == "complete", self.gate_passed, self.failed_checks,
                        self.checks, self.agent_survival, self.rule_survival, self.mean_return)

    @property
    def screen(self) -> Standing | None:
        """The screen's standing (None: not screened)."""
        if not self.screened:
            return None
        return Standing(self.state == "complete", self.screen_passed, self.screen_failed,
                        self.screen_checks, self.screen_agent, self.screen_rule,
                        self.mean_return)

    @property
    def ranked(self) -> Standing:
        """The standing the study ranks on: the screen's when screened, else the full one's."""
        return self.screen or self.full


def rank_key(r: TrialResult) -> tuple:
    """Sort key, best last: the full gate passed, then the screen as
    :func:`pipeline.training.ranking.rank_key` ranks a validate report (its gate passed, fewest
    failed checks, survival vs rule), then the held-out return. A trial without a screen ranks
    by that key of its full validate alone (as the validate stage ranks seeds); a complete
    trial of a screened study always has a screen, so the two shapes never meet."""
    if r.screen is None:
        return ranking.rank_key(r.full)
    return (r.state == "complete", r.gate_passed is True, *ranking.rank_key(r.screen)[1:])


def screen_key(r: TrialResult) -> tuple:
    """:func:`rank_key` without the full gate: the order trials are confirmed in."""
    key = rank_key(r)
    return key[:1] + key[2:] if r.screened else key


def objective(r: TrialResult) -> float:
    """The number TPE maximises: the screen's ranking folded into one value (each failed check
    outweighs any survival margin and return)."""
    s = r.ranked
    margin = max(-1.0, min(1.0, s.margin or 0.0))
    ret = math.tanh(r.mean_return or 0.0)
    return -2.0 * float(s.failed_checks or 0) + 0.5 * margin + 0.05 * ret


def _gate(stage: Any) -> tuple[bool | None, int | None, int | None, float | None,
                              float | None]:
    """A validate (or screen) stage's verdict: passed, failed checks, checks, agent and rule
    survival (the first engine's episodes)."""
    report = json.loads((stage.out_dir / "report.json").read_text(encoding="utf-8"))
    s = ranking.standing_from_report(report)
    return s.gate_passed, s.failed_checks, s.checks, s.agent_survival, s.rule_survival


def _seconds(stage: Any) -> float | None:
    """[s] How long a stage took when it ran (its record's, also when cached)."""
    try:
        record = json.loads((stage.out_dir / "stage.json").read_text(encoding="utf-8"))
    except (OSError, TypeError, json.JSONDecodeError):
        return None
    value = record.get("duration_s")
    return None if value is None else round(float(value), 3)


def measure(results: Sequence[Any], result: TrialResult) -> None:
    """Fill ``result`` from the stage results of a trial's run (train, screen, validate)."""
    from pipeline.tune.screen import SCREEN_STAGE

    by = {r.name: r for r in results}
    train, validate = by.get("train"), by.get(TRIAL_LAST_STAGE)
    screen = by.get(SCREEN_STAGE)
    result.cached = all(r.status in ("cached", "reused") for r in results)
    if train is not None:
        metrics = train.summary.get("metrics", {})
        result.mean_return = metrics.get("mean_return")
        if screen is None and validate is None:
            result.rule_survival = metrics.get("rule_based_survival")
            result.agent_survival = metrics.get("survival_rate")
    if screen is not None and screen.out_dir is not None:
        (result.screen_passed, result.screen_failed, result.screen_checks, result.screen_agent,
         result.screen_rule) = _gate(screen)
        result.screen_s = _seconds(screen)
    if validate is not None and validate.out_dir is not None:
        (result.gate_passed, result.failed_checks, result.checks, result.agent_survival,
         result.rule_survival) = _gate(validate)
        result.validate_s = _seconds(validate)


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
            progress: Progress, stages: Sequence[Any] | None = None, full: bool = False
            ) -> list[Any]:
    """Run a trial's stages into its run dir; returns the stage results.

    With ``tune.screen`` the trial runs twin, train and the screen, and ``full`` adds the full
    validate stage (the confirmation; the rest is cached by then). Without a screen it runs
    twin, train and validate.

    Args:
        stages: The pipeline's stages (default :func:`pipeline.stages.default_stages`); a trial
            runs those up to ``validate``.
    """
    from pipeline.runner import run_pipeline
    from pipeline.sweep.executors.worker import trial_stages
    from pipeline.tune.screen import SCREEN_STAGE, with_screen

    _all, before, _after = trial_stages(stages, last=TRIAL_LAST_STAGE)
    screen = mission.tune.screen
    if screen is not None:
        before = with_screen(before, screen, TRIAL_LAST_STAGE)
        if not full:
            names = [s.name for s in before]
            if SCREEN_STAGE in names:
                before = before[: names.index(SCREEN_STAGE) + 1]
    return run_pipeline(mission, trial_dir, stages=before, composed=composed, progress=progress,
                        reuse_siblings=True)


def remote_trial(composed: dict[str, Any], trial_dir: str,
                 stages: Sequence[Any] | None = None, clone_cache: str | None = None
                 ) -> dict[str, Any]:
    """A Ray task's body: run the trial, return its measures (no Optuna on the worker)."""
    import os

    from pipeline.sweep.executors.worker import TRIAL_LOG, FileProgress
    from pipeline.training.warm_start import CACHE_ENV

    if clone_cache:
        os.environ[CACHE_ENV] = clone_cache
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
