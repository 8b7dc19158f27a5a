"""Onboard vs ground decisions for the same telemetry: every disagreement, listed.

The research caught pipeline discrepancies by replaying the downlinked telemetry through the
ground copy of the agent and lining the two decision streams up. :func:`compare` does that on
two decoded decision tables (``pipeline downlink decode`` of the satellite's packets, and of
``pipeline replay``'s). Rows are lined up on the record time (``time [s]``), which is restart
safe: the cycle number restarts at 0 with the serve loop, the telemetry's time does not.

A disagreement is one of: a record present on one side only; a different ``action``,
``authority`` or ``approval``; an action probability or observation component differing by
more than ``tolerance``; different translator problems.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import polars as pl

from schemas.errors import PacketError

KEY = "time [s]"
EXACT = ("action", "authority", "approval")


@dataclass
class Comparison:
    """Lined-up decisions and their disagreements.

    Attributes:
        matched: Records present on both sides.
        onboard_only: Records the ground did not reproduce.
        ground_only: Records the onboard downlink does not hold (lost, thinned or never sent).
        disagreements: One row per (record, field) that differs: ``time [s]``, ``cycle
            onboard``, ``cycle ground``, ``field``, ``onboard``, ``ground``, ``difference``.
    """

    matched: int
    onboard_only: int
    ground_only: int
    disagreements: pl.DataFrame

    @property
    def agree(self) -> bool:
        return self.disagreements.height == 0

    def by_field(self) -> dict[str, int]:
        if self.disagreements.height == 0:
            return {}
        counts = self.disagreements.group_by("field").len().sort("field")
        return dict(zip(counts["field"].to_list(), counts["len"].to_list(), strict=True))


def load_decisions(inputs: Sequence[Path]) -> tuple[pl.DataFrame, list[dict[str, Any]]]:
    """Decision table and column metadata from a decoded ``.parquet`` or from packets.

    Raises:
        PacketError: an input does not exist.
    """
    from pipeline.downlink.decode import decode

    paths = [Path(p) for p in inputs]
    missing = [str(p) for p in paths if not p.exists()]
    if missing:
        raise PacketError(f"downlink: no such input {missing}; give packet files, directories "
                          "or a decoded .parquet")
    if len(paths) == 1 and paths[0].suffix == ".parquet":
        table = pl.read_parquet(paths[0])
        sidecar = paths[0].with_name(paths[0].stem + ".schema.json")
        columns = json.loads(sidecar.read_text())["columns"] if sidecar.exists() else []
        return table, columns
    decoded = decode(paths)
    return decoded.decisions, decoded.columns


def _prepared(table: pl.DataFrame, side: str) -> pl.DataFrame:
    if KEY not in table.columns:
        raise PacketError(f"downlink compare: the {side} table has no {KEY!r} column to line "
                          f"records up on; columns: {table.columns[:8]}...")
    keep = [c for c in table.columns if c == KEY or c == "cycle" or c in EXACT or c == "problems"
            or c.startswith(("prob.", "obs."))]
    return table.select(keep).filter(pl.col(KEY).is_not_null()).unique(KEY, keep="first",
                                                                        maintain_order=True)


def compare(onboard: pl.DataFrame, ground: pl.DataFrame, tolerance: float = 1e-3) -> Comparison:
    """Line up two decision tables on record time and list every disagreement.

    Args:
        onboard: Decoded from the satellite's packets.
        ground: Decoded from the ground replay of the same telemetry.
        tolerance: Largest accepted |onboard - ground| of a probability or an observation
            component (both dimensionless); the declared precision is the natural choice.

    Raises:
        PacketError: a table has no ``time [s]`` column.
    """
    a, b = _prepared(onboard, "onboard"), _prepared(ground, "ground")
    joined = a.join(b, on=KEY, how="full", coalesce=True, suffix=" ground")
    both = set(a.columns) & set(b.columns) - {KEY}
    cyc_a = "cycle" if "cycle" in a.columns else None
    cyc_b = "cycle ground" if "cycle" in b.columns else None
    present_a = pl.col(cyc_a).is_not_null() if cyc_a else pl.lit(True)
    present_b = pl.col(cyc_b).is_not_null() if cyc_b else pl.lit(True)
    rows: list[pl.DataFrame] = []

    def emit(frame: pl.DataFrame, field: str, on: pl.Expr, gr: pl.Expr, diff: pl.Expr) -> None:
        rows.append(frame.select(
            pl.col(KEY),
            (pl.col(cyc_a) if cyc_a else pl.lit(None)).cast(pl.Int64).alias("cycle onboard"),
            (pl.col(cyc_b) if cyc_b else pl.lit(None)).cast(pl.Int64).alias("cycle ground"),
            pl.lit(field).alias("field"),
            on.cast(pl.String).alias("onboard"),
            gr.cast(pl.String).alias("ground"),
            diff.cast(pl.Float64).alias("difference"),
        ))

    only_a = joined.filter(present_a & ~present_b)
    only_b = joined.filter(~present_a & present_b)
    matched = joined.filter(present_a & present_b)
    emit(only_a, "record", pl.lit("present"), pl.lit("missing"), pl.lit(None))
    emit(only_b, "record", pl.lit("missing"), pl.lit("present"), pl.lit(None))
    for col in sorted(both - {"cycle"}):
        on, gr = pl.col(col), pl.col(f"{col} ground")
        if col in EXACT:
            differs = matched.filter(on.ne_missing(gr))
            emit(differs, col, on, gr, pl.lit(None))
        elif col == "problems":
            differs = matched.filter(on.list.join("; ").ne_missing(gr.list.join("; ")))
            emit(differs, col, on.list.join("; "), gr.list.join("; "), pl.lit(None))
        else:
            d = (on - gr).abs()
            differs = matched.filter((d > tolerance) | (on.is_null() != gr.is_null())
                                     | (on.is_nan() != gr.is_nan()))
            emit(differs, col, on, gr, on - gr)
    table = pl.concat(rows).sort([KEY, "field"]) if rows else pl.DataFrame()
    return Comparison(matched.height, only_a.height, only_b.height, table)
