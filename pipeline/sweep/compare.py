"""The algorithm comparison: a sweep over ``train.algorithm`` scored trial by trial.

``pipeline run MISSION train.algorithm=ppo,a2c,dqn`` trains each algorithm as a trial; then
each finished trial runs the validate stage in its own run dir (the same gate for every
algorithm), its policy is exported into a bundle archive, and the bundle's runtime decides
over a replayed twin telemetry file. One row per trial, saved as :data:`COMPARE_CSV` and
:data:`COMPARE_MD` in the sweep dir:

* ``gate``: the validate gate's verdict, and the checks it failed.
* ``survival`` / ``rule``: six-month (``validate.survival_duration``) survival of the agent and
  of the rule-based policy on the same episodes, per the first survival engine.
* ``responsiveness``: the smallest share of cells whose chosen action differs from the grid's
  most common one, over the validate grids.
* ``train_s``: the train stage's wall time (as recorded when it ran).
* ``bundle_bytes``: size of the ``.tar.zst`` archive.
* ``cycle_us``: median wall time of the runtime's cycle (translate, decide, record) over
  :data:`CYCLES` replayed records, in this process.
"""

from __future__ import annotations

import json
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from pipeline.rundir import write_text_atomic
from pipeline.runner import run_pipeline
from pipeline.sweep.table import Row
from pipeline.sweep.trial import Trial

if TYPE_CHECKING:
    from pipeline.stages.base import Stage
    from schemas.mission import MissionConfig

COMPARE_CSV = "comparison.csv"
COMPARE_MD = "comparison.md"
#: Replayed records per cycle-time measurement.
CYCLES = 500
FIELDS = ("algorithm", "gate", "failed_checks", "survival", "rule", "responsiveness",
          "train_s", "bundle_bytes", "cycle_us", "run_dir")


def is_algorithm_sweep(trials: Sequence[Trial]) -> bool:
    """True when the sweep varies ``train.algorithm``."""
    return len({str(t.settings.get("train.algorithm", "")) for t in trials}) > 1


def read_report(validate_dir: Path) -> dict[str, Any]:
    """Gate, survival and responsiveness from a validate stage's ``report.json``."""
    report = json.loads((validate_dir / "report.json").read_text(encoding="utf-8"))
    gate = report.get("gate", {})
    failed = sorted(k for k, ok in gate.get("checks", {}).items() if not ok)
    out: dict[str, Any] = {"gate": "passed" if gate.get("passed") else "FAILED",
                           "failed_checks": " ".join(failed)}
    for surv in report.get("survival", {}).values():
        pol = surv.get("policies", {})
        if "agent" in pol and "rule_based" in pol:
            out["survival"] = pol["agent"]["survival_rate"]
            out["rule"] = pol["rule_based"]["survival_rate"]
            break
    changes = [r["action_change"] for r in report.get("responsiveness", [])]
    out["responsiveness"] = min(changes) if changes else None
    return out


def bundle_and_cycle(mission: MissionConfig, train_dir: Path, cycles: int = CYCLES
                     ) -> dict[str, Any]:
    """Export the trained policy into an archive (its size) and time the runtime's cycle."""
    from flight_bundle.bundle import load_bundle
    from flight_bundle.runtime import Runtime
    from pipeline.telemetry_writer import rollout_records
    from pipeline.training.export import bundle_files, export_policy, make_manifest, write_bundle
    from pipeline.training.trained import load_trained
    from schemas.bundle import DownlinkConfig, ValidationSummary

    trained = load_trained(train_dir)
    spec = mission.observation_spec
    meta, arrays = export_policy(trained, spec, trained.action_names)
    files = bundle_files(meta, arrays, spec, mission.action_spec, mission.translator_config,
                         DownlinkConfig())
    manifest = make_manifest(mission.name, files, ValidationSummary(passed=None), spec.size,
                             meta.action_names)
    with tempfile.TemporaryDirectory() as tmp:
        archive = Path(tmp) / "bundle.tar.zst"
        write_bundle(files, manifest, Path(tmp) / "bundle", archive)
        size = archive.stat().st_size
        bundle = load_bundle(archive)
    records = rollout_records(mission, seed=1, duration_s=mission.episode.decision_interval
                              * (cycles - 1))
    runtime = Runtime(bundle, _NullSink())
    times = []
    for record in records[:cycles]:
        t0 = time.perf_counter()
        runtime.cycle(record)
        times.append(time.perf_counter() - t0)
    return {"bundle_bytes": size, "cycle_us": float(np.median(times) * 1e6)}


class _NullSink:
    """Takes the runtime's records and keeps none (the cycle is timed, not the encoder)."""

    def decision(self, record: Any) -> None:
        return None

    def event(self, record: Any) -> None:
        return None

    def close(self) -> None:
        return None


def compare_algorithms(
    trials: Sequence[Trial], rows: Sequence[Row], stages: Sequence[Stage], sweep_dir: Path,
    log: Callable[[str], None] = lambda _msg: None,
) -> list[dict[str, Any]]:
    """Validate, bundle and time every finished trial; save and return the comparison rows.

    Args:
        trials: The sweep's trials.
        rows: Their table rows (run dirs and statuses).
        stages: All the pipeline's stages (those up to ``validate`` run per trial).
        sweep_dir: Where :data:`COMPARE_CSV` and :data:`COMPARE_MD` go.
        log: One-line notes.
    """
    names = [s.name for s in stages]
    upto = list(stages)[: names.index("validate") + 1] if "validate" in names else list(stages)
    by_id = {t.trial_id: t for t in trials}
    out = []
    for row in rows:
        trial = by_id[row.trial_id]
        entry: dict[str, Any] = {"algorithm": trial.mission.train.algorithm,
                                 "run_dir": row.run_dir}
        if row.status != "done":
            entry["gate"] = f"trial {row.status}"
            out.append(entry)
            continue
        results = run_pipeline(trial.mission, Path(row.run_dir), stages=upto,
                               composed=trial.composed)
        by_name = {r.name: r for r in results}
        train = by_name["train"]
        entry["train_s"] = _train_seconds(train.out_dir)
        if "validate" in by_name and by_name["validate"].out_dir is not None:
            entry.update(read_report(by_name["validate"].out_dir))
        entry.update(bundle_and_cycle(trial.mission, train.out_dir))
        log(f"compare {entry['algorithm']}: gate {entry.get('gate')}, survival "
            f"{entry.get('survival')} vs rule {entry.get('rule')}, cycle "
            f"{entry['cycle_us']:.0f} us")
        out.append(entry)
    write_comparison(sweep_dir, out)
    return out


def _train_seconds(train_dir: Path | None) -> float | None:
    """The train stage's wall time, as its record in the run dir says (None if unknown)."""
    if train_dir is None:
        return None
    record = train_dir / "stage.json"
    try:
        return float(json.loads(record.read_text(encoding="utf-8"))["duration_s"])
    except (OSError, KeyError, ValueError, TypeError):
        return None


def _cell(value: Any) -> str:
    if value is None or value == "":
        return "-"
    if isinstance(value, float):
        return f"{value:.3g}" if abs(value) < 1000 else f"{value:.0f}"
    return str(value)


def write_comparison(sweep_dir: Path, rows: Sequence[dict[str, Any]]) -> str:
    """Save the rows as CSV and as a Markdown table; returns the Markdown."""
    lines = [",".join(FIELDS)]
    for r in rows:
        lines.append(",".join(_cell(r.get(f)).replace(",", ";") for f in FIELDS))
    write_text_atomic(Path(sweep_dir) / COMPARE_CSV, "\n".join(lines) + "\n")
    md = ["| " + " | ".join(FIELDS[:-1]) + " |", "|" + "---|" * (len(FIELDS) - 1)]
    for r in rows:
        md.append("| " + " | ".join(_cell(r.get(f)) for f in FIELDS[:-1]) + " |")
    text = "\n".join(md) + "\n"
    write_text_atomic(Path(sweep_dir) / COMPARE_MD, text)
    return text
