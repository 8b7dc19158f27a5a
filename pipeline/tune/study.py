"""The study: Optuna (TPE, median pruner) on SQLite, trials run here or as Ray tasks."""

from __future__ import annotations

import json
import os
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from pipeline.progress import Progress
from pipeline.rundir import stage_key
from pipeline.tune.overrides import (
    apply_entries,
    as_overrides,
    lookup,
    merged,
    override_entries,
    override_key,
    write_override_file,
)
from pipeline.tune.space import (
    current_value,
    effective_value,
    optuna_params,
    search_space,
    suggest,
)
from pipeline.tune.trial import (
    CheckpointReporter,
    PrunedError,
    PruningProgress,
    TrialResult,
    measure,
    objective,
    rank_key,
    remote_trial,
    run_one,
    screen_key,
)
from schemas.errors import ConfigError, PipelineError, Problem, StageError
from schemas.mission import MissionConfig

if TYPE_CHECKING:
    import optuna

STUDY_DB = "study.db"
TRIALS_DIR = "trials"
RESULTS_JSON = "tune.json"
#: Clones of the warm start kept by their inputs (see :mod:`pipeline.training.warm_start`).
CLONES_DIR = "clones"


@dataclass
class TuneResult:
    """A finished (or budget-stopped) study.

    Attributes:
        out_dir: The tune dir (``study.db``, ``trials/``, the override file, ``tune.json``).
        study_name: The Optuna study's name in ``study.db``.
        results: Every trial of the study, best first.
        best: The best finished trial (None when none finished).
        override_file: The best trial's override file (None when none finished).
        ran: Trials this command ran (the rest were in the study before).
        budget_stopped: The budget ran out before every trial started.
        confirmed: Trial numbers validated in full after the screen.
    """

    out_dir: Path
    study_name: str
    results: list[TrialResult]
    best: TrialResult | None
    override_file: Path | None
    ran: int
    budget_stopped: bool
    confirmed: list[int] = field(default_factory=list)


@dataclass
class _Plan:
    """One trial asked of the study and made ready to run."""

    trial: optuna.Trial
    values: dict[str, Any]
    overrides: list[str]
    composed: dict[str, Any]
    mission: MissionConfig
    run_dir: Path
    reporter: CheckpointReporter
    started: float = field(default_factory=time.time)


def _validate(where: str, data: dict[str, Any]) -> MissionConfig:
    from pydantic import ValidationError

    from schemas.loader import format_validation_error

    try:
        return MissionConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc, where)) from exc


class Study:
    """An Optuna study of one mission file (with fixed overrides) in ``<out>/study.db``.

    Args:
        mission_path: The mission file.
        overrides: Fixed Hydra overrides every trial gets (e.g. a shorter ``train.timesteps``).
        out_dir: The tune dir.
        log: One-line notes.
        stages: The pipeline's stages (default: the real ones); trials run up to ``validate``.
    """

    def __init__(self, mission_path: Path, overrides: Sequence[str], out_dir: Path,
                 log: Callable[[str], None] = lambda _m: None,
                 stages: Sequence[Any] | None = None):
        import optuna

        from pipeline.runner import config_hash
        from schemas.loader import compose

        self.optuna = optuna
        self.stages = list(stages) if stages is not None else None
        self.mission_path, self.overrides = Path(mission_path), list(overrides)
        self.out_dir, self.log = Path(out_dir).absolute(), log
        self.file = compose(self.mission_path, ())
        self.composed = compose(self.mission_path, self.overrides)
        self.mission = _validate(str(self.mission_path), self.composed)
        params = search_space(self.mission, str(self.mission_path))
        if not self.mission.tune.space:  # a setting fixed on the command line is not searched
            fixed = {override_key(o) for o in self.overrides}
            params = [p for p in params if p.key not in fixed]
        self.params = params
        self.config_hash = config_hash
        space = [p.__dict__ for p in self.params]
        self.name = f"{self.mission.name}-" + stage_key(
            "tune", 1, {"mission": self.composed, "space": space}, {})[:10]
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.confirmed: dict[int, TrialResult] = {}
        optuna.logging.set_verbosity(optuna.logging.WARNING)
        s = self.mission.tune
        storage = optuna.storages.RDBStorage(f"sqlite:///{self.out_dir / STUDY_DB}")
        self.study = optuna.create_study(
            study_name=self.name, storage=storage, direction="maximize", load_if_exists=True,
            pruner=optuna.pruners.MedianPruner(
                n_startup_trials=s.prune_after_trials, n_warmup_steps=s.warmup_checkpoints),
        )
        before = self.study.get_trials(deepcopy=False)
        # Reseeded per resume, so a resumed study does not redraw the same startup trials.
        self.study.sampler = optuna.samplers.TPESampler(
            seed=s.seed + len(before), n_startup_trials=s.startup_trials, multivariate=True)
        self._requeue_stale(before)
        if not before:
            self._queue_mission_itself()

    # -- bookkeeping

    def _requeue_stale(self, trials: Sequence[Any]) -> None:
        running = self.optuna.trial.TrialState.RUNNING
        for t in trials:
            if t.state == running:  # the study was killed while it ran: resume its run dir
                self.study.tell(t.number, state=self.optuna.trial.TrialState.FAIL)
                self.study.enqueue_trial(t.params)
                self.log(f"trial {t.number} was cut short; queued again (it resumes)")

    def _queue_mission_itself(self) -> None:
        """Trial 0 is the mission as it is (when its values lie in the space)."""
        values = {p.key: effective_value(self.mission, p.key) for p in self.params}
        outside = [p.key for p in self.params if not p.contains(values[p.key])]
        if outside:
            self.log(f"the mission's own {', '.join(outside)} lie outside the space: trial 0 "
                     "is the sampler's")
            return
        self.study.enqueue_trial(optuna_params(self.params, values),
                                 user_attrs={"origin": "mission"})

    def counted(self) -> int:
        """Trials that count toward ``--trials``: finished, pruned, or failed for a reason."""
        states = self.optuna.trial.TrialState
        return sum(
            1 for t in self.study.get_trials(deepcopy=False)
            if t.state in (states.COMPLETE, states.PRUNED)
            or (t.state == states.FAIL and "result" in t.user_attrs)
        )

    # -- one trial

    def plan(self) -> _Plan | None:
        """Ask the study for a trial and resolve its mission (None: it failed to validate)."""
        trial = self.study.ask()
        values = suggest(trial, self.params)
        entries = override_entries(self.composed, self.mission, values)
        overrides = merged([*self.overrides, *as_overrides(entries)])
        try:  # the same mission Hydra composes from ``overrides`` (the override file's test)
            composed = apply_entries(self.composed, entries)
            mission = _validate(f"{self.mission_path} (trial {trial.number})", composed)
        except ConfigError as exc:
            self.finish(TrialResult(trial.number, "failed", values, error=str(exc),
                                    overrides=overrides), trial)
            return None
        run_dir = self.out_dir / TRIALS_DIR / self.config_hash(mission)
        run_dir.mkdir(parents=True, exist_ok=True)

        def report(step: int, value: float) -> bool:
            trial.report(value, step)
            return trial.should_prune()

        reporter = CheckpointReporter(run_dir, mission.train.seeds[0], report)
        return _Plan(trial, values, overrides, composed, mission, run_dir, reporter)

    def finish(self, result: TrialResult, trial: optuna.Trial) -> None:
        """Tell the study how a trial ended and keep its row in the trial's user attrs."""
        states = self.optuna.trial.TrialState
        trial.set_user_attr("result", json.loads(json.dumps(result.__dict__, default=str)))
        if result.state == "complete":
            self.study.tell(trial, objective(result))
        elif result.state == "pruned":
            self.study.tell(trial, state=states.PRUNED)
        else:
            self.study.tell(trial, state=states.FAIL)
        what = {"complete": _verdict(result), "pruned": f"pruned after {result.checkpoints} "
                "checkpoints", "failed": f"failed: {result.error}"}[result.state]
        cached = " (cached)" if result.cached else ""
        self.log(f"trial {result.number}: {what} ({result.wall_s:.0f} s{cached})")

    def run_local(self, plan: _Plan) -> TrialResult:
        """Run a planned trial in this process (pruned from inside its training)."""
        from pipeline.sweep.executors.worker import TRIAL_LOG, FileProgress

        result = TrialResult(plan.trial.number, "complete", plan.values, str(plan.run_dir),
                             overrides=plan.overrides)
        progress = PruningProgress(FileProgress(plan.run_dir / TRIAL_LOG), plan.reporter)
        try:
            measure(run_one(plan.mission, plan.composed, plan.run_dir, progress, self.stages),
                    result)
        except PrunedError:
            result.state = "pruned"
        except PipelineError as exc:
            if isinstance(exc.__cause__, PrunedError):
                result.state = "pruned"
            else:
                result.state, result.error = "failed", str(exc)
        except Exception as exc:  # a bug in a stage or a broken output: the study goes on
            result.state, result.error = "failed", f"{type(exc).__name__}: {exc}"
        if result.state == "complete":
            plan.reporter.poll()  # a cached trial's checkpoints, for the pruner's medians
        result.checkpoints = plan.reporter.count
        result.wall_s = time.time() - plan.started
        return result

    # -- results

    def results(self) -> list[TrialResult]:
        """Every trial with a row (its full validate when confirmed), best first."""
        rows = []
        for t in self.study.get_trials(deepcopy=False):
            data = t.user_attrs.get("result")
            if data:
                row = TrialResult(**data)
                rows.append(self.confirmed.get(row.number, row))
        return sorted(rows, key=rank_key, reverse=True)

    # -- confirmation

    def to_confirm(self) -> list[TrialResult]:
        """The best ``tune.confirm`` complete trials by the screen among those it passed."""
        if self.mission.tune.screen is None:
            return []
        passed = [r for r in self.results() if r.state == "complete" and r.screen_passed]
        return sorted(passed, key=screen_key, reverse=True)[: self.mission.tune.confirm]

    def full_validate_s(self) -> float:
        """[s] A full validate's expected time: the screens' median scaled by the episode-days
        flown (0 before any screen finished, or without a screen)."""
        screen = self.mission.tune.screen
        times = [r.screen_s for r in self.results() if r.screen_s]
        if screen is None or not times:
            return 0.0
        from pipeline.tune.screen import screened

        v, cut = self.mission.validate_, screened(self.mission, screen).validate_
        full_days = v.survival_episodes * (v.survival_duration or self.mission.episode.duration)
        return statistics.median(times) * full_days / (cut.survival_episodes
                                                       * cut.survival_duration)

    def confirm(self, r: TrialResult) -> TrialResult:
        """Run a trial's full validate stage in its run dir (cached when it ran before)."""
        from pipeline.sweep.executors.worker import TRIAL_LOG, FileProgress

        started = time.time()
        run_dir = Path(r.run_dir)
        composed = apply_entries(self.composed, override_entries(self.composed, self.mission,
                                                                 r.values))
        mission = _validate(f"{self.mission_path} (trial {r.number})", composed)
        full = TrialResult(**{**r.__dict__, "overrides": list(r.overrides)})
        try:
            measure(run_one(mission, composed, run_dir, FileProgress(run_dir / TRIAL_LOG),
                            self.stages, full=True), full)
        except PipelineError as exc:
            full.error = f"full validate: {exc}"
        self.confirmed[r.number] = full
        self.log(f"trial {r.number} confirmed: {_verdict(full)} ({time.time() - started:.0f} s)")
        return full

    def write_best(self, best: TrialResult, total: int) -> Path:
        """Write the best trial's override file into the tune dir; returns its path."""
        composed = apply_entries(self.composed,
                                 override_entries(self.composed, self.mission, best.values))
        trial_mission = _validate(f"{self.mission_path} (trial {best.number})", composed)
        file_mission = _validate(str(self.mission_path), self.file)
        entries: dict[str, Any] = {}
        was: dict[str, Any] = {}
        for key in dict.fromkeys(override_key(o) for o in best.overrides):
            found, value = lookup(composed, key)
            if not found or effective_value(trial_mission, key) == effective_value(file_mission, key):
                continue  # the same as the mission file says (or its default gives)
            entries[key] = value
            known, old = lookup(self.file, key)
            was[key] = old if known else f"default {current_value(file_mission, key)}"
        path = self.out_dir / f"{self.mission.name}.tuned.yaml"
        passes = ("PASSES the full validate gate" if best.gate_passed else
                  "does NOT pass: " + ("its full validate gate failed" if best.checks is not None
                                       else "its full validate gate was not run"))
        header = [
            f"pipeline tune {self.mission_path}: study {self.name} ({self.out_dir / STUDY_DB})",
            f"best of {total} trials: trial {best.number}; {passes}",
            f"verdicts: {_verdict(best)}",
            f"trial run dir: {best.run_dir}",
            "Only the settings that differ from the mission file; review, then: pipeline check "
            f"{self.mission_path} --override {path.name}",
        ]
        write_override_file(path, entries, header, was)
        return path


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.0f} %"


def _gate_text(passed: bool | None, failed: int | None, checks: int | None) -> str:
    if checks is None:
        return "not run"
    return "gate passed" if passed else f"gate failed ({failed} of {checks} checks)"


def _verdict(r: TrialResult) -> str:
    ret = "-" if r.mean_return is None else f"{r.mean_return:.4g}"
    full = (f"full: {_gate_text(r.gate_passed, r.failed_checks, r.checks)}, survival "
            f"{_pct(r.agent_survival)} vs rule {_pct(r.rule_survival)}")
    if not r.screened:
        return f"{full}; return {ret}"
    screen = (f"screen: {_gate_text(r.screen_passed, r.screen_failed, r.screen_checks)}, "
              f"survival {_pct(r.screen_agent)} vs rule {_pct(r.screen_rule)}")
    return f"{screen}; {full}; return {ret}"


def run_study(
    mission_path: Path,
    overrides: Sequence[str],
    out_dir: Path,
    *,
    trials: int | None = None,
    executor: str = "local",
    budget_s: float | None = None,
    ray_options: dict[str, Any] | None = None,
    progress: Progress | None = None,
    log: Callable[[str], None] = lambda _m: None,
    stages: Sequence[Any] | None = None,
) -> TuneResult:
    """Run (or resume) the study until it has ``trials`` trials or the budget is spent.

    Args:
        mission_path: The mission file.
        overrides: Fixed Hydra overrides for every trial.
        out_dir: The tune dir (the study, the trials' run dirs, the override file).
        trials: Trials the study should have (default ``tune.trials``); a rerun continues.
        executor: ``local`` (one trial after another here) or ``ray`` (Ray tasks).
        budget_s: [s] Stop starting trials once this long, less the time kept for the
            confirmations' full validates (estimated from the screens), has passed.
        ray_options: Options of :class:`pipeline.sweep.executors.ray_cluster.RayExecutor`.
        progress: Where the bar over trials goes.
        log: One-line notes.
        stages: The pipeline's stages (default: the real ones); trials run up to ``validate``.

    Raises:
        ConfigError: a bad mission, override or search space, or an executor that cannot start.
        StageError: no trial finished.
    """
    from pipeline.training.warm_start import CACHE_ENV

    study = Study(mission_path, overrides, out_dir, log, stages)
    clones = str(study.out_dir / CLONES_DIR)
    before_env = os.environ.get(CACHE_ENV)
    os.environ[CACHE_ENV] = clones  # trials with the same warm start inputs clone once
    try:
        return _run(study, mission_path, overrides, trials, executor, budget_s, ray_options,
                    progress, log, clones)
    finally:
        if before_env is None:
            os.environ.pop(CACHE_ENV, None)
        else:
            os.environ[CACHE_ENV] = before_env


def _run(study: Study, mission_path: Path, overrides: Sequence[str], trials: int | None,
         executor: str, budget_s: float | None, ray_options: dict[str, Any] | None,
         progress: Progress | None, log: Callable[[str], None], clones: str) -> TuneResult:
    from pipeline.progress import NullProgress

    target = trials if trials is not None else study.mission.tune.trials
    bar = (progress or NullProgress()).task("tune trials", total=target)
    bar.update(study.counted())
    started = time.time()
    state = {"ran": 0, "budget": False}

    def may_start(running: int = 0) -> bool:
        if study.counted() + running >= target:
            return False
        # The confirmations' full validates are kept inside the budget (one per trial whose
        # screen passed, up to tune.confirm: nothing is kept while there is none to confirm).
        reserve = len(study.to_confirm()) * study.full_validate_s()
        if budget_s is not None and time.time() - started + reserve >= budget_s:
            if not state["budget"]:
                kept = f", {reserve / 60:.1f} min kept to confirm" if reserve else ""
                log(f"budget of {budget_s / 60:.1f} min spent{kept}: no more trials started")
            state["budget"] = True
            return False
        return True

    def done(result: TrialResult, plan: _Plan) -> None:
        study.finish(result, plan.trial)
        state["ran"] += 1
        bar.update(study.counted())

    if executor == "local":
        if ray_options and any(v is not None for v in ray_options.values()):
            raise ConfigError([Problem("--executor local", "", "Ray options need --executor ray")])
        while may_start():
            plan = study.plan()
            if plan is not None:
                done(study.run_local(plan), plan)
    elif executor == "ray":
        _run_ray(study, may_start, done, ray_options or {}, clones)
    else:
        raise ConfigError([Problem("--executor", "", f"expected local or ray, got {executor!r}")])
    bar.done()
    confirmed = [study.confirm(r).number for r in study.to_confirm()]
    results = study.results()
    best = next((r for r in results if r.state == "complete"), None)
    path = study.write_best(best, len(results)) if best is not None else None
    from pipeline.rundir import write_json_atomic

    write_json_atomic(study.out_dir / RESULTS_JSON, json.loads(json.dumps(
        {"study": study.name, "mission": str(mission_path), "overrides": list(overrides),
         "space": [p.__dict__ for p in study.params], "override_file": str(path or ""),
         "trials": [r.__dict__ for r in results]}, default=str)))
    if best is None:
        raise StageError(f"tune {study.out_dir}: no trial finished; see {RESULTS_JSON} and each "
                         f"trial's trial.log under {study.out_dir / TRIALS_DIR}")
    return TuneResult(study.out_dir, study.name, results, best, path, state["ran"],
                      state["budget"], confirmed)


def _run_ray(study: Study, may_start: Callable[[int], bool],
             done: Callable[[TrialResult, _Plan], None], options: dict[str, Any],
             clones: str) -> None:
    """Trials as Ray tasks; the driver reports their checkpoints and cancels pruned ones."""
    from pipeline.sweep.executors.ray_cluster import RayExecutor

    executor = RayExecutor(**{k: v for k, v in options.items() if v is not None})
    ray = executor.ray
    started_here = executor._connect()
    try:
        cpus = float(ray.cluster_resources().get("CPU", 1.0))
        slots = max(1, int(cpus // max(executor.cpus_per_trial, 1e-9)))
        task = ray.remote(remote_trial).options(
            num_cpus=executor.cpus_per_trial, num_gpus=executor.gpus_per_trial,
            max_retries=executor.max_retries, retry_exceptions=False)
        running: dict[Any, _Plan] = {}
        study.log(f"trials as Ray tasks, {slots} at a time ({executor.describe()['address']})")
        while True:
            while len(running) < slots and may_start(len(running)):
                plan = study.plan()
                if plan is not None:
                    running[task.remote(plan.composed, str(plan.run_dir), study.stages,
                                        clones)] = plan
            if not running:
                return
            finished, _ = ray.wait(list(running), num_returns=1, timeout=2.0)
            for ref in finished:
                plan = running.pop(ref)
                try:
                    data = ray.get(ref)
                    result = TrialResult(**{**data, "number": plan.trial.number,
                                            "values": plan.values, "overrides": plan.overrides})
                except ray.exceptions.RayError as exc:
                    result = TrialResult(plan.trial.number, "failed", plan.values,
                                         str(plan.run_dir), error=f"{type(exc).__name__}: {exc}",
                                         overrides=plan.overrides)
                if result.state == "complete":
                    plan.reporter.poll()
                result.checkpoints = plan.reporter.count
                result.wall_s = time.time() - plan.started
                done(result, plan)
            for ref, plan in list(running.items()):
                if plan.reporter.poll():
                    ray.cancel(ref, force=True)
                    running.pop(ref)
                    done(TrialResult(plan.trial.number, "pruned", plan.values, str(plan.run_dir),
                                     checkpoints=plan.reporter.count,
                                     wall_s=time.time() - plan.started,
                                     overrides=plan.overrides), plan)
    finally:
        if started_here:
            ray.shutdown()
