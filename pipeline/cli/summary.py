"""The closing tables of ``pipeline run``: one row per stage, or one row per sweep trial."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from rich.table import Table

if TYPE_CHECKING:
    from pipeline.runner import StageResult
    from pipeline.sweep.table import Row


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def summary_table(results: list[StageResult], run_dir: Path) -> Table:
    """One row per stage: status, time, key figures and where its artifacts are."""
    table = Table(title=f"pipeline run: {run_dir}")
    table.add_column("stage", style="cyan")
    table.add_column("status")
    table.add_column("time", justify="right")
    table.add_column("metrics", overflow="fold")
    table.add_column("artifacts", overflow="fold")
    colour = {"ran": "green", "resumed": "green", "cached": "dim", "reused": "dim"}
    for r in results:
        metrics = r.summary.get("metrics", {}) if isinstance(r.summary, dict) else {}
        artifacts = r.summary.get("artifacts", {}) if isinstance(r.summary, dict) else {}
        where = [str(r.out_dir / path) for path in artifacts.values()] if r.out_dir else []
        if r.out_dir and not where:
            where = [str(r.out_dir)]
        status = r.status + (f" ({r.note})" if r.note else "")
        table.add_row(
            r.name,
            f"[{colour.get(r.status, 'yellow')}]{status}[/]",
            f"{r.duration_s:.1f} s" if r.duration_s else "-",
            "\n".join(f"{k}={_fmt(v)}" for k, v in metrics.items()),
            "\n".join(where),
        )
    return table


def _cell(value: Any) -> str:
    if value is None or value == "":
        return "-"
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def sweep_table(rows: list[Row], sweep_dir: Path) -> Table:
    """One row per trial: settings, status, survival, return, validation, wall time."""
    table = Table(title=f"sweep: {sweep_dir}")
    keys: list[str] = []
    for row in rows:
        keys.extend(k for k in row.settings if k not in keys)
    table.add_column("trial", style="cyan")
    for key in keys:
        table.add_column(key)
    for name in ("status", "survival", "return", "validation", "wall", "attempts"):
        table.add_column(name, justify="right" if name != "status" else "left")
    for r in rows:
        status = ("[bold green]best[/] " if r.best else "") + (
            r.status if r.status == "done" else f"[red]{r.status}[/]"
        )
        table.add_row(
            r.trial_id, *(_cell(r.settings.get(k)) for k in keys), status,
            _cell(r.survival_rate), _cell(r.mean_return), _cell(r.validation_pass_rate),
            f"{r.wall_s:.1f} s", str(r.attempts),
        )
    return table
