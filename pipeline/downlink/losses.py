"""What the decoder could not recover, in rows, per cause.

Cycle numbers run without a hole within a run (every received record, refused or not, is a
decision row), and each decision-tier packet's tier header names its window (first cycle,
records, k). So, per run and tier stream:

- a window some of whose packets arrived is short of ``ceil(records / k)`` rows by what its
  received packets do not hold;
- between two received windows, the cycles neither covers are whole windows lost;

each counted as ``damaged packet`` when a damaged packet of that APID (or one whose header
could not be read) lies in the sequence counts around the loss, else ``sequence gap``. Rows
lost after the last received window of a run cannot be counted from the packets (nothing
after them says they existed). The other causes: ``missing layout`` (packets of a layout
neither a meta packet nor ``--bundle``/``--layout`` gave: rows read from their body heads),
``crash`` (the open window a killed encoder left in its write-ahead, not yet sent, and rows
the encoder reported torn at its next start), and ``refused record`` (rows the satellite
decided "no recommendation" for, listed by reason: they are rows of the table, not lost).
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import polars as pl

from flight_bundle.downlink import codec, wire
from flight_bundle.downlink.journal import JOURNAL_FILE, read_journal
from flight_bundle.downlink.slots import StateSlots
from pipeline.downlink.packets import Damaged, PacketTable, run_of
from schemas.errors import PacketError


@dataclass(frozen=True)
class Loss:
    """Rows not recovered (or, for ``refused record``, rows refused onboard), and why."""

    cause: str
    rows: int
    run: int
    stream: str
    detail: str


def windows_of(bulk, seqs: np.ndarray) -> dict[int, list[int]]:
    """first cycle -> [records, k, rows received, lowest seq, highest seq] of one stream's windows."""
    windows: dict[int, list[int]] = {}
    if bulk is None:
        return windows
    for first, records, k, n, sq in zip(bulk.window_first_cycle.tolist(), bulk.window_records.tolist(),
                                         bulk.k.tolist(), bulk.n.tolist(), seqs.tolist(), strict=True):
        w = windows.setdefault(first, [records, max(k, 1), 0, sq, sq])
        w[2] += n
        w[3], w[4] = min(w[3], sq), max(w[4], sq)
    return windows


def stream_losses(
    windows: dict[int, list[int]], every: dict[int, int], stream: str, run: int,
    damaged_seqs: set[int], unreadable: bool,
) -> list[Loss]:
    """The rows one stream of one run is short of: ``windows`` its own (:func:`windows_of`),
    ``every`` the run's windows seen in any stream (first cycle -> records)."""
    if not windows:  # no packet of this stream decoded: every window of the run lost here
        why = "damaged packet" if damaged_seqs or unreadable else "sequence gap"
        return [Loss(why, records, run, stream, f"window from cycle {first} ({records} records): no "
                     "packet of this stream decoded (rows as if unthinned)")
                for first, records in sorted(every.items())]
    out: list[Loss] = []
    order = sorted(every)
    mine = sorted(windows)

    def cause(lo: int, hi: int) -> str:
        inside = any(lo < s < hi for s in damaged_seqs) or unreadable
        return "damaged packet" if inside else "sequence gap"

    def around(first: int) -> tuple[int, int]:
        """The highest seq received before the window and the lowest after it (this stream)."""
        before = [windows[f][4] for f in mine if f < first]
        after = [windows[f][3] for f in mine if f > first]
        lo = max(before) if before else min(windows[f][3] for f in mine) - wire.SEQ_MODULO
        hi = min(after) if after else max(windows[f][4] for f in mine) + wire.SEQ_MODULO
        return lo, hi

    for i, first in enumerate(order):
        records = every[first]
        if first in windows:
            _, k, got, _, _ = windows[first]
            want = math.ceil(records / k)
            if want > got:
                out.append(Loss(cause(*around(first)), want - got, run, stream,
                                f"window from cycle {first}: {got} of {want} rows received"))
        else:
            out.append(Loss(cause(*around(first)), records, run, stream,
                            f"window from cycle {first} ({records} records): no packet of this stream "
                            "received (rows as if unthinned)"))
        if i + 1 < len(order):
            end, nxt = first + records, order[i + 1]
            if nxt > end:
                out.append(Loss(cause(*around(end)), nxt - end, run, stream,
                                f"cycles {end}..{nxt - 1}: no packet of their windows received"))
    return out


def missing_layout_losses(table: PacketTable, rows: np.ndarray, run_index: np.ndarray) -> list[Loss]:
    """Rows in packets of an unknown layout, read from their body heads (no layout needed)."""
    if not len(rows):
        return []
    dctx = wire.tier_decompressor()
    per: dict[tuple[int, int], dict[int, list[int]]] = {}
    ud, ue = table.user_data(rows)
    for j, a, b in zip(rows.tolist(), ud.tolist(), ue.tolist(), strict=True):
        key = (int(run_index[j]), int(table.layout_id[j]))
        counts = per.setdefault(key, {}).setdefault(int(table.apid[j]), [0, 0])
        counts[0] += 1
        try:
            body = dctx.decompress(table.buf[a + wire.TIER_HEADER.size : b], max_output_size=1 << 24)
            counts[1] += codec.BODY_HEAD.unpack_from(body)[0]
        except Exception:  # noqa: BLE001 - an events or meta packet, or damage: no rows counted
            pass
    out = []
    for (run, lid), apids in per.items():
        packets = sum(c[0] for c in apids.values())
        rows_lost = max(c[1] for c in apids.values())
        out.append(Loss("missing layout", rows_lost, run, "all tiers",
                        f"layout 0x{lid:08x}: {packets} packets on APIDs "
                        f"{sorted(hex(a) for a in apids)} not decodable: no meta packet received and "
                        "no --bundle/--layout giving it"))
    return out


def journal_losses(inputs: Iterable[Path | str], runs: list[str], run_ids: list[int],
                   dir_runs: dict[str, list[int]]) -> list[Loss]:
    """Rows of open windows found in the outboxes' write-ahead (not in any packet yet).

    A write-ahead belongs to the run its outbox's state slots name (their run id); a run whose
    packets are not among the inputs is added to ``runs`` and ``run_ids``."""
    out = []
    for item in inputs:
        path = Path(item)
        if not path.is_dir():
            continue
        for j in sorted(path.rglob(JOURNAL_FILE)):
            rec = read_journal(j)
            if rec is None or not (rec.rows or rec.torn_bytes):
                continue
            run = _journal_run(j.parent, runs, run_ids, dir_runs)
            out.append(Loss("crash", len(rec.rows) + (1 if rec.torn_bytes else 0), run, "all tiers",
                            f"{j}: {len(rec.rows)} rows of the open window in the write-ahead, not in "
                            "packets (the encoder was killed, or is still running): sent at that "
                            "outbox's next start" + (f"; {rec.torn_bytes} bytes torn (one row)"
                                                     if rec.torn_bytes else "")))
    return out


def _journal_run(outbox: Path, runs: list[str], run_ids: list[int], dir_runs: dict[str, list[int]]) -> int:
    """The run of an outbox's write-ahead: the run id its state slots hold (-1 unreadable)."""
    try:
        rid = int(StateSlots(outbox, fsync=False).load().get("run", -1))
    except (PacketError, OSError, ValueError, TypeError):
        rid = -1
    if rid >= 0 and rid in run_ids:
        return run_ids.index(rid)
    if rid < 0 and dir_runs.get(str(outbox)):  # no run id to go by: the directory's last run
        return dir_runs[str(outbox)][-1]
    runs.append(str(outbox))
    run_ids.append(rid)
    dir_runs.setdefault(str(outbox), []).append(len(runs) - 1)
    return len(runs) - 1


def recovered_losses(events: pl.DataFrame) -> list[Loss]:
    """Rows the encoder reported lost when it took back a crashed window (``downlink_recovered``)."""
    out = []
    for detail, run in events.filter(pl.col("kind") == "downlink_recovered").select("detail", "run").iter_rows():
        try:
            d = json.loads(detail)
        except ValueError:
            continue
        lost = d.get("rows_lost") if isinstance(d, dict) else None
        if isinstance(lost, int) and lost > 0:
            out.append(Loss("crash", lost, run, "all tiers",
                            f"encoder restart: {d.get('rows_recovered', 0)} rows of the killed run's open "
                            f"window sent, {lost} lost ({d.get('reason') or 'torn write-ahead entry'})"))
    return out


#: Listed packets that are intact but not decodable here: not damage.
NOT_DAMAGE = ("unknown layout", "foreign APID", "schema version")
_NUMBER = re.compile(r"-?\d+(\.\d+)?(e-?\d+)?")


def refused(decisions: pl.DataFrame) -> tuple[list[Loss], list[tuple[str, int]]]:
    """Rows decided "no recommendation" with a reason, and the reasons counted (numbers as #)."""
    if "action" not in decisions.columns or "problems" not in decisions.columns:
        return [], []
    rows = decisions.filter(pl.col("action").is_null() & (pl.col("problems").list.len() > 0))
    reasons: dict[str, int] = {}
    for problems in rows["problems"].to_list():
        key = _NUMBER.sub("#", problems[0])[:160]
        reasons[key] = reasons.get(key, 0) + 1
    by_run = rows.group_by("run").len().sort("run").iter_rows() if "run" in rows.columns else []
    losses = [Loss("refused record", n, run, "tier 0", "decided 'no recommendation' onboard; "
                   "the row is in the table") for run, n in by_run]
    return losses, sorted(reasons.items(), key=lambda x: (-x[1], x[0]))


def damaged_by_run(damaged: list[Damaged], dir_runs: dict[str, list[int]],
                   ) -> tuple[dict[tuple[int, int], set[int]], set[int]]:
    """Seq counts of damaged packets per (run, APID), and the runs with a damaged run of bytes
    whose header could not be read. A damaged packet's run id is not trusted (its CRC failed):
    it counts for every run of the directory it came from."""
    seqs: dict[tuple[int, int], set[int]] = {}
    unreadable: set[int] = set()
    for d in damaged:
        if d.reason.startswith(NOT_DAMAGE):
            continue
        for run in dir_runs.get(run_of(d.source), ()):
            if d.apid is None or d.seq is None:
                unreadable.add(run)
            else:
                seqs.setdefault((run, d.apid), set()).add(d.seq)
    return seqs, unreadable
