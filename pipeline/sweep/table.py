"""The sweep table: one row per trial (settings, status, survival, return, validation, time).

Rows come from :class:`TrialOutcome` records (what an executor returns per trial) and the
stage summaries inside them: the train stage's ``metrics.survival_rate`` / ``mean_return``
and the validate stage's gate (share of gated checks passed). Saved as :data:`TABLE_CSV` (one
column per swept key) and :data:`TABLE_JSON` in the sweep dir.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pipeline.rundir import write_json_atomic, write_text_atomic
from pipeline.sweep.trial import TRIAL_LAST_STAGE, Trial, TrialOutcome

TABLE_CSV = "sweep.csv"
TABLE_JSON = "sweep.json"

#: Metric names read from a train stage summary, first match wins (``metrics`` mapping).
SURVIVAL_KEYS = ("survival_rate", "best_survival_rate", "eval_survival_rate")
RETURN_KEYS = ("mean_return", "best_mean_return", "eval_mean_return", "return")
#: Metric names read from a validate stage summary.
PASS_RATE_KEYS = ("pass_rate", "checks_pass_rate", "validation_pass_rate")


def validation_pass_rate(summary: dict[str, Any] | None) -> float | None:
    """Share of the validate stage's gated checks that passed (its ``gate.checks``)."""
    direct = _metric(summary, PASS_RATE_KEYS)
    if direct is not None:
        return direct
    checks = ((summary or {}).get("gate") or {}).get("checks") or {}
    if not isinstance(checks, dict) or not checks:
        return None
    return sum(bool(v) for v in checks.values()) / len(checks)


def _metric(summary: dict[str, Any] | None, keys: Iterable[str]) -> float | None:
    metrics = (summary or {}).get("metrics") or {}
    for key in keys:
        value = metrics.get(key)
        if isinstance(value, int | float) and not isinstance(value, bool):
            return float(value)
    return None


@dataclass
class Row:
    """One row of the sweep table (see the module docstring)."""

    trial_id: str
    settings: dict[str, Any]
    status: str
    survival_rate: float | None
    mean_return: float | None
    validation_pass_rate: float | None
    wall_s: float
    attempts: int
    train_status: str
    run_dir: str
    error: str = ""
    best: bool = False


def make_row(trial: Trial, outcome: TrialOutcome) -> Row:
    """The table row of one trial from its outcome."""
    train = outcome.stage(TRIAL_LAST_STAGE) or {}
    validate = outcome.stage("validate") or {}
    return Row(
        trial_id=trial.trial_id,
        settings=trial.settings,
        status=outcome.status,
        survival_rate=_metric(train.get("summary"), SURVIVAL_KEYS),
        mean_return=_metric(train.get("summary"), RETURN_KEYS),
        validation_pass_rate=validation_pass_rate(validate.get("summary")),
        wall_s=outcome.wall_s,
        attempts=outcome.attempts,
        train_status=str(train.get("status", "-")),
        run_dir=outcome.run_dir,
        error=outcome.error,
    )


def best_row(rows: Sequence[Row]) -> Row | None:
    """The finished trial with the highest survival rate, then mean return (None if none)."""

    def score(row: Row) -> tuple[float, float]:
        def num(x: float | None) -> float:
            return -math.inf if x is None or math.isnan(x) else x

        return num(row.survival_rate), num(row.mean_return)

    done = [r for r in rows if r.status == "done"]
    return max(done, key=score) if done else None


def write_table(sweep_dir: Path, rows: Sequence[Row], extra: dict[str, Any]) -> None:
    """Save the table as CSV (one settings column per swept key) and JSON."""
    keys: list[str] = []
    for row in rows:
        keys.extend(k for k in row.settings if k not in keys)
    header = [
        "trial_id", *keys, "status", "survival_rate", "mean_return", "validation_pass_rate",
        "wall_s", "attempts", "train_status", "best", "run_dir", "error",
    ]
    lines: list[list[Any]] = [header]
    for r in rows:
        lines.append(
            [
                r.trial_id, *(r.settings.get(k, "") for k in keys), r.status,
                _blank(r.survival_rate), _blank(r.mean_return), _blank(r.validation_pass_rate),
                f"{r.wall_s:.3f}", r.attempts, r.train_status, r.best, r.run_dir, r.error,
            ]
        )
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerows(lines)
    write_text_atomic(sweep_dir / TABLE_CSV, buf.getvalue())
    payload = {**extra, "trials": [r.__dict__ for r in rows]}
    write_json_atomic(sweep_dir / TABLE_JSON, json.loads(json.dumps(payload, default=str)))


def _blank(value: float | None) -> Any:
    return "" if value is None else value


def describe(row: Row) -> str:
    """``survival 0.95, return 12.3`` for a log line."""

    def f(x: float | None) -> str:
        return "-" if x is None else f"{x:.4g}"

    return f"survival {f(row.survival_rate)}, return {f(row.mean_return)}"
