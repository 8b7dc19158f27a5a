"""Sweeps: expand mission files and overrides into trials, and gather trial results in one table.

A sweep comes from three places, combined as a Cartesian product:

* **Comma lists on the command line**, Hydra's sweep syntax: ``train.learning_rate=1e-4,3e-4``
  (also ``range(0,3)`` and any other Hydra sweep). ``train.seeds=[0,1,2]`` is a list value, not a
  sweep; see seeds below.
* **Lists in the mission file where the schema expects one value**: ``learning_rate: [1e-4,
  3e-4]`` or ``capacity: ["10 W*h", "20 W*h"]``. Fields that hold a list anyway (``seeds``,
  ``net_arch``, vectors such as ``"[0.1, 0.1, 0.34] m"``) are never read as a sweep.
* **Several mission files** in one command (``pipeline run missions/*.yaml``).

In a sweep every training seed is its own trial (``train.seeds=[0,1,2]`` gives three), so seeds
run in parallel on a cluster. Each trial is a normal run dir (``<sweep>/trials/<trial id>/``)
running the stages up to and including ``train``, with its own checkpoints and resume. The table
(:data:`TABLE_CSV`, :data:`TABLE_JSON` in the sweep dir) has one row per trial: its settings,
status, survival rate, mean return, validation pass rate (filled for the trial that was
validated), wall time, and where its run dir is. The best trial (survival rate first, then mean
return, the training stage's own order) goes on to validate and bundle in its run dir.
"""

from __future__ import annotations

import copy
import itertools
import json
import time
import types
import typing
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ValidationError

from pipeline.rundir import stage_key, write_json_atomic
from pipeline.sweep.table import (
    TABLE_CSV,
    TABLE_JSON,
    TRIAL_LAST_STAGE,
    Row,
    TrialOutcome,
    best_row,
    describe,
    make_row,
    validation_pass_rate,
    write_table,
)
from schemas.errors import ConfigError, PipelineError, Problem, StageError
from schemas.mission import MissionConfig

__all__ = [
    "TABLE_CSV", "TABLE_JSON", "TRIALS_DIR", "TRIAL_LAST_STAGE", "SweepResult", "Trial",
    "TrialOutcome", "expand", "file_axes", "run_sweep", "split_overrides", "sweep_hash",
]

TRIALS_DIR = "trials"


@dataclass(frozen=True)
class Trial:
    """One point of a sweep: a resolved mission and what makes it differ from its siblings.

    Attributes:
        trial_id: Stable name of its run dir (``003-lime-1a2b3c4d``).
        source: The mission file it came from.
        settings: The swept keys and this trial's value for each (as written, with units).
        mission: The resolved, validated mission (one seed in ``train.seeds``).
        composed: The composed mission (with units), saved as the trial's ``mission.yaml``.
    """

    trial_id: str
    source: str
    settings: dict[str, Any]
    mission: MissionConfig
    composed: dict[str, Any]


# --- expansion -------------------------------------------------------------------------------


def _is_scalar(annotation: Any) -> bool:
    """Whether a field holds one value (number, string, flag, choice), possibly optional."""
    if annotation in (int, float, str, bool):
        return True
    origin = typing.get_origin(annotation)
    if origin is typing.Literal:
        return True
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        return bool(args) and all(_is_scalar(a) for a in args)
    return False


def _model_of(annotation: Any) -> type[BaseModel] | None:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        found = [m for a in typing.get_args(annotation) if (m := _model_of(a)) is not None]
        return found[0] if len(found) == 1 else None
    return None


def _container_of(annotation: Any) -> tuple[str, type[BaseModel]] | None:
    """``("list", Model)`` for tuple[Model, ...], ``("dict", Model)`` for dict[str, Model]."""
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin in (tuple, list) and args and (model := _model_of(args[0])) is not None:
        return "list", model
    if origin is dict and len(args) == 2 and (model := _model_of(args[1])) is not None:
        return "dict", model
    return None


def file_axes(data: Any, model: type[BaseModel] = MissionConfig, prefix: str = "") -> list[
    tuple[str, list[Any]]
]:
    """Lists in composed mission data where the schema expects one value.

    Args:
        data: The composed mission (plain containers).
        model: The model ``data`` is validated against.
        prefix: Dotted path of ``data`` (for nested calls).

    Returns:
        ``(dotted key, values)`` per sweep axis, in field order.
    """
    axes: list[tuple[str, list[Any]]] = []
    if not isinstance(data, dict):
        return axes
    for name, info in model.model_fields.items():
        key = info.alias or name
        if key not in data:
            continue
        value = data[key]
        path = f"{prefix}{key}"
        annotation = info.annotation
        if _is_scalar(annotation):
            if isinstance(value, list):
                if not value:
                    raise ConfigError(
                        [Problem("sweep", path, "expected one value or a list of values to "
                                 "sweep, got an empty list")]
                    )
                axes.append((path, list(value)))
            continue
        if (sub := _model_of(annotation)) is not None:
            axes.extend(file_axes(value, sub, f"{path}."))
        elif (container := _container_of(annotation)) is not None:
            kind, sub = container
            if kind == "list" and isinstance(value, list):
                for i, item in enumerate(value):
                    axes.extend(file_axes(item, sub, f"{path}.{i}."))
            elif kind == "dict" and isinstance(value, dict):
                for k, item in value.items():
                    axes.extend(file_axes(item, sub, f"{path}.{k}."))
    return axes


def _set(data: dict[str, Any], dotted: str, value: Any) -> None:
    node: Any = data
    parts = dotted.split(".")
    for part in parts[:-1]:
        node = node[int(part)] if isinstance(node, list) else node[part]
    last = parts[-1]
    if isinstance(node, list):
        node[int(last)] = value
    else:
        node[last] = value


def _get(data: Any, dotted: str) -> Any:
    node = data
    for part in dotted.split("."):
        node = node[int(part)] if isinstance(node, list) else node.get(part)
    return node


def split_overrides(overrides: Sequence[str]) -> tuple[list[str], list[tuple[str, list[str]]]]:
    """Separate plain overrides from sweeps (``key=a,b``, ``key=range(0,3)``).

    Returns:
        ``(plain overrides, [(key, ["key=a", "key=b"]), ...])``.

    Raises:
        ConfigError: an override Hydra cannot parse.
    """
    from hydra.core.override_parser.overrides_parser import OverridesParser

    try:
        parsed = OverridesParser.create().parse_overrides(list(overrides))
    except Exception as exc:
        raise ConfigError([Problem("override", "", f"cannot parse: {exc}")]) from exc
    plain: list[str] = []
    sweeps: list[tuple[str, list[str]]] = []
    for text, override in zip(overrides, parsed, strict=True):
        if override.is_sweep_override():
            key = override.get_key_element()
            values = [f"{key}={v}" for v in override.sweep_string_iterator()]
            if not values:
                raise ConfigError([Problem("override", key, f"the sweep {text!r} is empty")])
            sweeps.append((key, values))
        else:
            plain.append(text)
    return plain, sweeps


def _validate(where: str, data: dict[str, Any]) -> MissionConfig:
    from schemas.loader import format_validation_error

    try:
        return MissionConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc, where)) from exc


def _trial_id(index: int, mission: MissionConfig) -> str:
    return f"{index:03d}-{mission.name}-{stage_key('trial', 1, mission, {})[:8]}"


def expand(
    missions: Sequence[str | Path], overrides: Sequence[str] = (), *, split_seeds: bool = True
) -> list[Trial]:
    """Every trial of a sweep over mission files, command-line sweeps and in-file lists.

    Args:
        missions: Mission files (one or more).
        overrides: Hydra overrides; comma lists and other Hydra sweeps become sweep axes.
        split_seeds: Make each training seed its own trial.

    Returns:
        The trials, in order: mission file, then command-line axes, then in-file axes, then seed.

    Raises:
        ConfigError: a bad file or override, or a trial whose values do not validate (all
            problems of all trials are reported at once, each naming its trial's settings).
    """
    from schemas.loader import compose

    plain, sweeps = split_overrides(overrides)
    trials: list[Trial] = []
    problems: list[Problem] = []
    for path in missions:
        where = str(path)
        for combo in itertools.product(*(values for _, values in sweeps)):
            composed = compose(path, [*plain, *combo])
            cli = {key: _get(composed, key) for key, _ in sweeps}
            axes = file_axes(composed)
            for point in itertools.product(*(values for _, values in axes)):
                data = copy.deepcopy(composed)
                settings: dict[str, Any] = {}
                if len(missions) > 1:
                    settings["mission"] = where
                settings.update(cli)
                for (key, _), value in zip(axes, point, strict=True):
                    _set(data, key, value)
                    settings[key] = value
                seeds = _get(data, "train.seeds") if split_seeds else None
                seed_list = seeds if isinstance(seeds, list) and len(seeds) > 1 else [None]
                for seed in seed_list:
                    one = copy.deepcopy(data)
                    row = dict(settings)
                    if seed is not None:
                        _set(one, "train.seeds", [seed])
                        row["train.seeds"] = seed
                    label = ", ".join(f"{k}={v}" for k, v in row.items()) or "base"
                    try:
                        mission = _validate(f"{where} ({label})", one)
                    except ConfigError as exc:
                        problems.extend(exc.problems)
                        continue
                    trials.append(
                        Trial(
                            trial_id=_trial_id(len(trials), mission),
                            source=where,
                            settings=row,
                            mission=mission,
                            composed=one,
                        )
                    )
    if problems:
        raise ConfigError(problems)
    return trials


def sweep_hash(trials: Sequence[Trial]) -> str:
    """A short hash of every trial's resolved mission (names the default sweep dir)."""
    return stage_key("sweep", 1, [t.mission for t in trials], {})[:12]

# --- orchestration ---------------------------------------------------------------------------


@dataclass
class SweepResult:
    """A finished sweep: its dir, the table rows, the best row and the best trial's stages."""

    sweep_dir: Path
    rows: list[Row]
    best: Row | None
    best_stages: list[Any] = field(default_factory=list)


def run_sweep(
    trials: Sequence[Trial],
    executor: Any,
    sweep_dir: Path,
    *,
    force: bool = False,
    log: Callable[[str], None] = lambda _msg: None,
    finish_best: bool = True,
    progress: Any = None,
    stages: Sequence[Any] | None = None,
) -> SweepResult:
    """Run every trial through an executor, tabulate, then validate and bundle the best.

    Args:
        trials: From :func:`expand`.
        executor: A :class:`pipeline.sweep.executors.Executor`.
        sweep_dir: Where the table and the trials' run dirs go (on the shared storage).
        force: ``--force`` for the best trial's bundle gate.
        log: One-line notes (trial finished, retried, failed).
        finish_best: Run the stages after ``train`` for the best trial.
        progress: Progress for the best trial's remaining stages.
        stages: The stages (default: the registry); trials run those up to ``train``.

    Returns:
        The :class:`SweepResult`; the table is saved in ``sweep_dir`` either way.

    Raises:
        StageError: no trial finished (the table, with every error, is saved first), or the
            best trial's validate or bundle stage failed.
    """
    from pipeline.sweep.executors.base import trial_stages

    sweep_dir = Path(sweep_dir).absolute()
    (sweep_dir / TRIALS_DIR).mkdir(parents=True, exist_ok=True)
    plan = [
        {"trial_id": t.trial_id, "source": t.source, "settings": t.settings} for t in trials
    ]
    extra = {"executor": executor.describe(), "started": time.strftime("%Y-%m-%dT%H:%M:%S"),
             "plan": plan}
    write_json_atomic(sweep_dir / "plan.json", json.loads(json.dumps(extra, default=str)))
    all_stages, before, _after = trial_stages(stages)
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
    if finish_best and len(all_stages) > len(before):
        from pipeline.runner import run_pipeline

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
    import os

    try:
        tmp = link.with_name(f".{link.name}.{os.getpid()}")
        tmp.unlink(missing_ok=True)
        tmp.symlink_to(os.path.relpath(target, link.parent))
        os.replace(tmp, link)
    except OSError:
        pass  # a convenience link only
