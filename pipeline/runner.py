"""The stage runner: twin -> train -> validate -> bundle, cached by input hash.

:func:`run_pipeline` walks the stages (:data:`pipeline.stages.STAGES`) in order. For each it computes a key from the
stage's config part and the digests of its upstream outputs, then

* ``cached``: a finished output with that key is in the run dir: skip it;
* ``reused``: a sibling run dir (same parent) has one: copy it in (default run dirs only);
* ``ran`` / ``resumed``: run it into a partial dir and rename that into place when it returns
  (a resumable stage, like training, gets its killed run's partial dir back).

``only`` runs one stage, ``from_`` a stage and everything after it; a stage named that way is
rerun even when a finished output exists (its upstream must be finished already). The runner
does the file I/O; stages only write inside the dir they are given; the CLI only prints.
"""

from __future__ import annotations

import difflib
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pipeline.progress import NullProgress, Progress
from pipeline.rundir import KEY_CHARS, RunDir, canonical, stage_key, write_json_atomic
from pipeline.stages import default_stages
from pipeline.stages.base import Stage, StageContext
from schemas.errors import PipelineError, StageError
from schemas.mission import MissionConfig


@dataclass
class StageResult:
    """What the runner did with one stage.

    Attributes:
        name: Stage name.
        status: ``ran``, ``resumed``, ``cached``, ``reused``, or ``skipped``.
        out_dir: The finished output dir (None when skipped).
        key: The stage's input hash (None when it could not be computed).
        summary: The stage's summary (artifacts, metrics), as recorded.
        duration_s: [s] Wall time of this run (0 when cached).
        note: Why it was skipped or where it was reused from.
    """

    name: str
    status: str
    out_dir: Path | None = None
    key: str | None = None
    summary: dict[str, Any] = field(default_factory=dict)
    duration_s: float = 0.0
    note: str = ""


def config_hash(mission: MissionConfig) -> str:
    """A short hash of the whole resolved mission (names the default run dir)."""
    return stage_key("mission", 1, mission, {})[:12]


def default_run_dir(mission: MissionConfig, runs_root: Path = Path("runs")) -> Path:
    """``runs/<mission>/<hash of the resolved mission>/``: the same command finds the same dir."""
    return Path(runs_root) / mission.name / config_hash(mission)


def _pick(name: str | None, known: Sequence[str], option: str) -> str | None:
    if name is None:
        return None
    if name in known:
        return name
    close = difflib.get_close_matches(name, list(known), n=1)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    raise StageError(f"{option}: no stage {name!r}{hint}; stages here: {', '.join(known)}")


def _selected(names: list[str], only: str | None, from_: str | None) -> set[str]:
    if only is not None and from_ is not None:
        raise StageError("--only and --from: give one of them, not both")
    if only is not None:
        return {only}
    if from_ is not None:
        return set(names[names.index(from_) :])
    return set(names)


def run_pipeline(
    mission: MissionConfig,
    run_dir: Path,
    *,
    only: str | None = None,
    from_: str | None = None,
    force: bool = False,
    progress: Progress | None = None,
    stages: Sequence[Stage] | None = None,
    composed: dict[str, Any] | None = None,
    reuse_siblings: bool = False,
) -> list[StageResult]:
    """Run the pipeline's stages for one mission into one run dir.

    Args:
        mission: The resolved mission.
        run_dir: The run directory (created if missing).
        only: Run just this stage (its upstream must be finished for this config).
        from_: Rerun this stage and every stage after it.
        force: Passed to the stages (the bundle gate uses it).
        progress: A :class:`~pipeline.progress.Progress` (default: silent).
        stages: The stages, in order (default: one of each in :data:`pipeline.stages.STAGES`).
        composed: The composed mission (with units) to save as ``mission.yaml``.
        reuse_siblings: Copy a finished output with the same key from a sibling run dir (the
            CLI does so for default run dirs, which all sit in ``runs/<mission>/``).

    Returns:
        One :class:`StageResult` per stage, in order.

    Raises:
        StageError: an unknown stage name, an upstream stage not finished, or a stage that
            failed (its partial output is left under a hidden name and never read as finished).
    """
    progress = progress if progress is not None else NullProgress()
    stages = list(stages) if stages is not None else default_stages()
    names = [s.name for s in stages]
    only = _pick(only, names, "--only")
    from_ = _pick(from_, names, "--from")
    selected = _selected(names, only, from_)
    explicit = only is not None or from_ is not None
    run = RunDir(run_dir)
    results: list[StageResult] = []
    with run.lock():
        _save_mission(run, mission, composed)
        digests: dict[str, str] = {}
        dirs: dict[str, Path] = {}
        for stage in stages:
            result = _one(
                stage, mission, run, digests, dirs, selected, explicit, force, progress,
                reuse_siblings,
            )
            results.append(result)
            _save_results(run, results)
    return results


def _one(
    stage: Stage,
    mission: MissionConfig,
    run: RunDir,
    digests: dict[str, str],
    dirs: dict[str, Path],
    selected: set[str],
    explicit: bool,
    force: bool,
    progress: Progress,
    reuse_siblings: bool,
) -> StageResult:
    name = stage.name
    absent = [n for n in stage.needs if n not in digests]
    if absent:
        if name in selected and explicit:
            raise StageError(
                f"stage {name}: needs {', '.join(absent)}, which is not finished for this config "
                f"in {run.root}; hint: run `pipeline run` without --only, or with --from "
                f"{absent[0]}"
            )
        note = f"needs {', '.join(absent)}"
        progress.log(f"{name}: skipped ({note})")
        return StageResult(name=name, status="skipped", note=note)
    key = stage_key(
        name, getattr(stage, "version", 1), stage.config_key(mission),
        {n: digests[n] for n in stage.needs},
    )
    record = run.finished(name, key)
    rerun = name in selected and explicit
    if record is not None and not rerun:
        progress.log(f"{name}: up to date (key {key[:KEY_CHARS]}), skipped")
        return _done(name, "cached", run, key, record, digests, dirs)
    if name not in selected:
        if record is None:
            # Not asked for; only a problem if a selected stage needs it (caught above).
            return StageResult(name=name, status="skipped", key=key, note="not selected")
        return _done(name, "cached", run, key, record, digests, dirs)
    if not rerun and reuse_siblings:
        source = run.find_elsewhere(name, key)
        if source is not None:
            record = run.adopt(name, key, source)
            progress.log(f"{name}: same inputs as {source}, reused")
            result = _done(name, "reused", run, key, record, digests, dirs)
            result.note = f"from {source.parent}"
            return result
    resumable = bool(getattr(stage, "resumable", False))
    partial, resuming = run.begin(name, key, resumable)
    ctx = StageContext(
        mission=mission,
        out_dir=partial,
        inputs={n: dirs[n] for n in stage.needs},
        force=force,
        progress=progress,
    )
    progress.log(f"{name}: {'resuming' if resuming else 'running'} (key {key[:KEY_CHARS]})")
    started = time.time()
    try:
        summary = stage.run(ctx)
    except PipelineError as exc:
        raise StageError(f"stage {name} failed: {exc}{_left(partial, resumable)}") from exc
    except Exception as exc:
        raise StageError(
            f"stage {name} failed: {type(exc).__name__}: {exc}{_left(partial, resumable)}"
        ) from exc
    record = run.commit(name, key, partial, canonical(summary or {}), started)
    status = "resumed" if resuming else "ran"
    result = _done(name, status, run, key, record, digests, dirs)
    result.duration_s = record["duration_s"]
    return result


def _left(partial: Path, resumable: bool) -> str:
    what = "a rerun continues from its checkpoints" if resumable else "a rerun starts it afresh"
    return f" (its unfinished output stays in {partial}, never read as finished; {what})"


def _done(
    name: str,
    status: str,
    run: RunDir,
    key: str,
    record: dict[str, Any],
    digests: dict[str, str],
    dirs: dict[str, Path],
) -> StageResult:
    digests[name] = record["digest"]
    dirs[name] = run.output(name)
    return StageResult(
        name=name,
        status=status,
        out_dir=run.output(name),
        key=key,
        summary=record.get("summary") or {},
    )


def _save_mission(run: RunDir, mission: MissionConfig, composed: dict[str, Any] | None) -> None:
    write_json_atomic(run.root / "mission.json", mission.model_dump(mode="json", by_alias=True))
    if composed is not None:
        import yaml

        from pipeline.rundir import write_text_atomic

        text = "# The composed mission this run used (defaults and overrides applied).\n"
        text += yaml.safe_dump(composed, sort_keys=False, allow_unicode=True)
        write_text_atomic(run.root / "mission.yaml", text)


def _save_results(run: RunDir, results: list[StageResult]) -> None:
    write_json_atomic(
        run.root / "run.json",
        {
            "stages": [
                {
                    "name": r.name,
                    "status": r.status,
                    "key": r.key,
                    "out_dir": str(r.out_dir) if r.out_dir else None,
                    "duration_s": r.duration_s,
                    "note": r.note,
                    "summary": r.summary,
                }
                for r in results
            ],
        },
    )
