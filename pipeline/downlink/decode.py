"""Ground decoder: downlink packet files -> tidy tables (polars), never crashing on damage.

:func:`decode` reads packet files or directories (one packet per file, or concatenated
streams), checks every packet's CRC (:mod:`pipeline.downlink.packets`), learns the layouts
from the meta packets (or from ``layouts=``), and decodes every intact decision-tier packet
column-wise, vectorised across packets, into one row per decision cycle. Damaged input never
raises: each damaged packet or byte run is listed with its reason (truncated, CRC mismatch,
foreign APID, newer schema, unknown layout, payload damaged), duplicates are decoded once and
counted, sequence gaps are listed per APID, and the thinning each window went through is
listed per tier.

Decoded columns carry their units in their names (``tlm.RW1_SPEED [rpm]``, ``time [s]``,
``obs.battery_charge_fraction [1]``); :func:`write_tables` also writes a sidecar schema JSON.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from datetime import UTC
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import zstandard

from flight_bundle.downlink import codec, wire
from pipeline.downlink import losses as loss
from pipeline.downlink import prefix_codes as downlink_prefix
from pipeline.downlink.bodies import parse_bodies
from pipeline.downlink.frames import column_name, restore_observation, rows_frame, stream_rows
from pipeline.downlink.meta import MAX_BODY, read_meta
from pipeline.downlink.packets import (
    Damaged,
    Gap,
    Packet,
    PacketTable,
    iter_inputs,
    read_packets,
    run_of,
    sequence_gaps,
    unique,
)
from pipeline.downlink.timebase import with_utc
from schemas.errors import ConfigError, Problem
from schemas.packet import SCHEMA_VERSION, PacketConfig, PacketLayout


@dataclass(frozen=True)
class Thinning:
    """One window of one tier that was sent thinned (every k-th record)."""

    apid: int
    tier: int
    window_first_cycle: int
    window_records: int
    k: int
    kept: int

    @property
    def thinned(self) -> int:
        return self.window_records - self.kept


@dataclass
class Decoded:
    """The decoder's output: the tables and everything it noticed on the way."""

    decisions: pl.DataFrame
    events: pl.DataFrame
    layouts: dict[int, PacketLayout]
    columns: list[dict[str, Any]]
    damaged: list[Damaged] = field(default_factory=list)
    gaps: list[Gap] = field(default_factory=list)
    thinning: list[Thinning] = field(default_factory=list)
    duplicates: int = 0
    repeated_acks: int = 0  # update acknowledgements sent again after a restart (dropped)
    packets: int = 0
    observation_unrecoverable: int = 0  # residual rows whose telemetry never arrived
    runs: list[str] = field(default_factory=list)  # per run: the directories its packets came from
    run_ids: list[int] = field(default_factory=list)  # per run: the run id its packets carry
    losses: list[loss.Loss] = field(default_factory=list)  # rows not recovered, per cause
    refused: list[tuple[str, int]] = field(default_factory=list)  # (reason, rows) refused onboard
    checks: list[str] = field(default_factory=list)  # meta packets against the given layouts

    def lost_rows(self) -> dict[str, int]:
        """Rows not recovered per cause (``refused record`` rows are in the table, not lost)."""
        out: dict[str, int] = {}
        for x in self.losses:
            if x.cause != "refused record":
                out[x.cause] = out.get(x.cause, 0) + x.rows
        return out

    def report(self) -> dict[str, Any]:
        return {
            "runs": self.runs,
            "run_ids": [f"0x{r:08x}" if r >= 0 else None for r in self.run_ids],
            "lost_rows": self.lost_rows(),
            "losses": [asdict(x) for x in self.losses],
            "refused": [{"reason": r, "rows": n} for r, n in self.refused],
            "checks": self.checks,
            "packets": self.packets,
            "decision_rows": self.decisions.height,
            "event_rows": self.events.height,
            "duplicates": self.duplicates,
            "repeated_acks": self.repeated_acks,
            "observation_unrecoverable": self.observation_unrecoverable,
            "damaged": [asdict(d) for d in self.damaged],
            "gaps": [asdict(g) for g in self.gaps],
            "thinning": [{**asdict(t), "thinned": t.thinned} for t in self.thinning],
        }


def packet_config_for(mission: Any) -> PacketConfig:
    """The mission's resolved downlink settings (what the bundle ships), checked by laying out.

    Raises:
        ConfigError: a precision, tier or column in ``downlink:`` does not fit the mission.
    """
    from schemas.packet import build_layout

    columns = {k: (v.quantity, v.unit) for k, v in mission.telemetry.columns.items()}
    epoch = mission.orbit.epoch_utc
    epoch = epoch if epoch.tzinfo is not None else epoch.replace(tzinfo=UTC)
    config = mission.downlink.packet_config(columns).model_copy(
        update={"epoch_utc": epoch.astimezone(UTC).isoformat()})
    try:
        build_layout(config, mission.observation_spec, mission.action_spec,
                     mission.translator_config, mission.name)
    except ValueError as exc:
        raise ConfigError([Problem("mission", "downlink", str(exc))]) from exc
    return config


# -- the decoder ----------------------------------------------------------------------------


def decode(
    inputs: Iterable[Path | str] | None = None,
    packets_in: Iterable[tuple[str, bytes]] | None = None,
    layouts: Sequence[PacketLayout] = (),
) -> Decoded:
    """Decode packet files (or in-memory ``(name, bytes)`` pairs); never raises on damage.

    ``layouts``: layouts whose meta packets may not have been received (``--layout``,
    ``--bundle``); a meta packet is then a check: one announcing another layout on their APIDs
    is listed in ``checks``. Packets are grouped in runs by the run id each carries (drawn when
    an outbox starts, kept across its restarts), wherever they were read from: rows are
    de-duplicated and tiers joined per run, sequence gaps are per run and APID.
    """
    inputs = list(inputs or ())
    sources = list(packets_in or ()) + list(iter_inputs(inputs))
    table, damaged = read_packets(sources)
    known = {layout.layout_id: layout for layout in layouts}
    given = dict(known)
    for j in np.flatnonzero(table.version != SCHEMA_VERSION).tolist():
        v = int(table.version[j])
        damaged.append(table.damaged(j, (
            f"schema version {v} is newer than this decoder's {SCHEMA_VERSION}; upgrade the ground software"
            if v > SCHEMA_VERSION else
            f"schema version {v} is not the wire schema {SCHEMA_VERSION} this decoder reads")))
    current = np.flatnonzero(table.version == SCHEMA_VERSION)
    run_ids, run_index, dir_runs = _runs(table, current)
    runs = [", ".join(d for d, rs in dir_runs.items() if r in rs) for r in range(len(run_ids))]
    announced = read_meta(table, current)
    checks = _check_meta(given, announced)
    known.update(announced)
    live, duplicates = unique(table, current)
    # every packet of a known layout on one of its APIDs; the rest are listed (input order)
    fits = np.zeros(len(live), bool)
    for lid, layout in known.items():
        fits |= (table.layout_id[live] == lid) & np.isin(table.apid[live], list(layout.apids))
    apids = {a: lid for lid, layout in known.items() for a in layout.apids}
    for j in live[~fits].tolist():
        apid, lid = int(table.apid[j]), int(table.layout_id[j])
        if lid not in known:
            why = (f"unknown layout id 0x{lid:08x}: its meta packets were not received "
                   "(pass --layout LAYOUT.json)") if apid in apids else (
                   f"foreign APID 0x{apid:03x}: not a stream of any known layout "
                   f"({sorted(hex(a) for a in apids)})")
        else:
            why = f"foreign APID 0x{apid:03x} for layout 0x{lid:08x}"
        damaged.append(table.damaged(j, why))
    keep = live[fits]
    gaps = [g for r in range(len(runs)) for g in sequence_gaps(table, keep[run_index[keep] == r], known, r)]
    losses = loss.missing_layout_losses(
        table, live[~fits & ~np.isin(table.layout_id[live], list(known))], run_index)
    bad_seqs, unreadable = loss.damaged_by_run(damaged, dir_runs)
    frames, events, thinning = [], [], []
    unrecoverable = 0
    columns: dict[str, dict[str, Any]] = {}
    dctx = wire.tier_decompressor()
    for (layout_id, layout), run in ((lo, r) for lo in known.items() for r in range(len(runs))):
        mine = keep[(table.layout_id[keep] == layout_id) & (run_index[keep] == run)]
        if not len(mine):
            continue
        rows_of = []
        seen: list[tuple[dict, str, set[int]]] = []  # per stream: its windows, name, damaged seqs
        for stream in layout.streams:
            rows = mine[table.apid[mine] == stream.apid]
            rows = rows[np.lexsort((table.seq[rows], table.time_s[rows]))]  # by time, then seq (stable)
            bodies, used, bad = _decompress(table, rows, dctx)
            damaged += bad
            bad_here = bad_seqs.get((run, stream.apid), set()) | {d.seq for d in bad}
            for f in stream.fields:
                columns.setdefault(column_name(f), {"field": f.name, "unit": f.unit, "tier": stream.tier,
                                                     "step": f.step, "kind": f.kind,
                                                     "signal": f.signal, "residual": f.residual})
            ud, _ = table.user_data(used)
            heads = table.arr[ud[:, None] + np.arange(wire.TIER_HEADER.size)].astype(np.int64)
            codes = downlink_prefix.tables(stream.fields)
            bulk, bad = parse_bodies(bodies, heads, table.time_s[used], len(stream.fields),
                                      codec.head_bases(stream.fields),
                                      codes)
            damaged += [table.damaged(used[k], why) for k, why in bad]
            if bulk is None:
                seen.append(({}, f"tier {stream.tier}", bad_here | {int(table.seq[j]) for j in used.tolist()}))
                continue
            parsed = np.delete(used, [k for k, _ in bad]) if bad else used
            seen.append((loss.windows_of(bulk, table.seq[parsed]), f"tier {stream.tier}",
                         bad_here | {int(table.seq[used[k]]) for k, _ in bad}))
            windows: dict[int, Thinning] = {}
            for j in np.flatnonzero(bulk.k > 1):
                w = windows.get(int(bulk.window_first_cycle[j]))
                kept = int(bulk.n[j]) + (w.kept if w else 0)
                windows[int(bulk.window_first_cycle[j])] = Thinning(
                    stream.apid, stream.tier, int(bulk.window_first_cycle[j]),
                    int(bulk.window_records[j]), int(bulk.k[j]), kept)
            thinning += windows.values()
            rows_of.append(stream_rows(stream, bulk))
        every = {f: w[0] for ws, _, _ in seen for f, w in ws.items()}
        for ws, name, bad_here in seen:
            losses += loss.stream_losses(ws, every, name, run, bad_here, run in unreadable)
        unrecoverable += restore_observation(layout, rows_of)
        tier_frames = [rows_frame(r, layout_id, run) for r in rows_of]
        if tier_frames:
            same = all(np.array_equal(r.cycles, rows_of[0].cycles) for r in rows_of)
            if same:  # every tier holds the same cycles in the same order: no join needed
                joined = pl.concat([tier_frames[0]] + [f.drop("cycle", "run") for f in tier_frames[1:]],
                                   how="horizontal")
            else:
                joined = tier_frames[0]
                for f in tier_frames[1:]:
                    joined = joined.join(f.drop("run"), on="cycle", how="full", coalesce=True)
                joined = joined.with_columns(pl.col("run").fill_null(run))
            frames.append(with_utc(joined, layout.epoch_utc))
        events += [(*e, run, layout.epoch_utc) for e in _events(
            [table.packet(j) for j in mine[table.apid[mine] == layout.events_apid].tolist()], damaged)]
    decisions = pl.concat(frames, how="diagonal_relaxed") if frames else pl.DataFrame()
    if "time [s]" in decisions.columns and not _in_order(decisions):
        decisions = decisions.sort(["time [s]", "cycle"], nulls_last=True)
    events_df = pl.DataFrame(events, schema={"time [s]": pl.Float64, "kind": pl.String,
                                             "detail": pl.String, "apid": pl.Int64,
                                             "seq": pl.Int64, "onboard clock [s]": pl.Float64,
                                             "run": pl.Int64, "epoch": pl.String}, orient="row")
    events_df, repeated = _drop_repeated_acks(_events_utc(events_df))
    losses += loss.recovered_losses(events_df) + loss.journal_losses(inputs, runs, run_ids, dir_runs)
    refused_rows, reasons = loss.refused(decisions)
    return Decoded(decisions, events_df, dict(known),
                   [{"name": k, **v} for k, v in columns.items()], damaged, gaps, thinning,
                   duplicates, repeated, len(table), unrecoverable, runs, run_ids, losses + refused_rows, reasons,
                   checks)


def _runs(table: PacketTable, rows: np.ndarray) -> tuple[list[int], np.ndarray, dict[str, list[int]]]:
    """The runs of ``rows`` by the run id every packet carries, in input order: their ids,
    each packet's run index (-1 outside ``rows``), and each input directory's runs."""
    run_index = np.full(len(table), -1, np.int64)
    ids = table.run_id[rows]
    uniq, first, inverse = np.unique(ids, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")  # runs in the order their first packet came
    rank = np.empty(len(order), np.int64)
    rank[order] = np.arange(len(order))
    run_index[rows] = rank[inverse.reshape(-1)]
    dir_runs: dict[str, list[int]] = {}
    pairs = np.unique(np.stack([table.src[rows], run_index[rows]]), axis=1) if len(rows) else np.zeros((2, 0))
    for src, run in sorted(zip(pairs[0].tolist(), pairs[1].tolist(), strict=True)):
        got = dir_runs.setdefault(run_of(table.names[int(src)]), [])
        if int(run) not in got:
            got.append(int(run))
    return [int(x) for x in uniq[order]], run_index, dir_runs


def _drop_repeated_acks(events: pl.DataFrame) -> tuple[pl.DataFrame, int]:
    """The events without the repeats of an update acknowledgement, and how many were dropped.

    The update watcher commits each outcome with a random id and sends it as ``ack`` in the
    event's detail; killed after the sink took the event but before it committed it as sent,
    it sends the event again after the restart with the same id. The first is kept.
    """
    if not events.height:
        return events, 0
    ack = pl.col("detail").str.json_path_match("$.ack")
    keep = ack.is_null() | pl.struct(pl.col("kind"), ack).is_first_distinct()
    kept = events.filter(keep)
    return kept, events.height - kept.height


def _events_utc(events: pl.DataFrame) -> pl.DataFrame:
    """The events table with ``time [UTC]`` beside ``time [s]``, each row by its layout's epoch."""
    epochs = events["epoch"].unique(maintain_order=True).to_list()
    if len(epochs) <= 1:
        return with_utc(events.drop("epoch"), epochs[0] if epochs else None)
    indexed = events.with_row_index("_row")
    parts = [with_utc(indexed.filter(pl.col("epoch").eq_missing(e)).drop("epoch"), e) for e in epochs]
    return pl.concat(parts).sort("_row").drop("_row")


def _check_meta(given: dict[int, PacketLayout], announced: dict[int, PacketLayout]) -> list[str]:
    """The meta packets against the layouts the ground was given (``--bundle``, ``--layout``)."""
    out = []
    for lid, layout in announced.items():
        if lid in given:
            out.append(f"meta packets of layout 0x{lid:08x} agree with the given layout")
            continue
        clash = [g for g in given.values() if set(g.apids) & set(layout.apids)]
        for g in clash:
            out.append(f"meta packets announce layout 0x{lid:08x} (mission {layout.mission!r}) on APIDs "
                       f"the given layout 0x{g.layout_id:08x} (mission {g.mission!r}) uses: they "
                       "disagree (another bundle flew); its packets are decoded by the meta packets' layout")
    return out


def _in_order(df: pl.DataFrame) -> bool:
    """True when the rows already run by time, then cycle, with no null time (no sort needed)."""
    t, c = df["time [s]"], df["cycle"]
    if t.null_count() or c.null_count():
        return False
    tn, cn = t.to_numpy(), c.to_numpy()
    dt = np.diff(tn)
    return bool(not np.isnan(tn).any() and (dt >= 0).all() and (cn[1:][dt == 0] > cn[:-1][dt == 0]).all())


def _decompress(
    table: PacketTable, rows: np.ndarray, dctx: zstandard.ZstdDecompressor,
) -> tuple[list[bytes], np.ndarray, list[Damaged]]:
    """The decision-tier bodies of ``rows`` (in order), the rows they came from, and the rows
    that could not be decompressed (no tier header, damaged frame)."""
    ud, ue = table.user_data(rows)
    view = memoryview(table.buf)
    bodies: list[bytes] = []
    used: list[int] = []
    bad: list[Damaged] = []
    for j, start, end in zip(rows.tolist(), (ud + wire.TIER_HEADER.size).tolist(), ue.tolist(), strict=True):
        if end < start:
            bad.append(table.damaged(j, f"payload damaged: {end - start + wire.TIER_HEADER.size} bytes of "
                                        "user data, no tier header"))
            continue
        try:
            bodies.append(dctx.decompress(view[start:end], max_output_size=MAX_BODY))
            used.append(j)
        except Exception as exc:  # noqa: BLE001 - a bad payload is reported, never raised
            bad.append(table.damaged(j, f"payload damaged: {exc}"))
    return bodies, np.array(used, np.int64), bad


def _events(packets: list[Packet], damaged: list[Damaged]) -> list[tuple]:
    rows = []
    dctx = zstandard.ZstdDecompressor()
    for p in packets:
        try:
            text = dctx.decompress(p.user_data[1:], max_output_size=MAX_BODY).decode()
            for line in text.splitlines():
                e = json.loads(line)
                t = e.get("time_s")
                c = e.get("clock_s")
                rows.append((float(t) if isinstance(t, int | float) else None, str(e.get("kind")),
                             json.dumps(e.get("detail"), sort_keys=True), p.apid, p.seq,
                             float(c) if isinstance(c, int | float) else None))
        except Exception as exc:  # noqa: BLE001
            damaged.append(Damaged(p.source, p.offset, len(p.raw), p.apid, p.seq,
                                   f"payload damaged: {exc}"))
    return rows


def write_tables(decoded: Decoded, out: Path) -> dict[str, Path]:
    """Write the decision table, the events table and the sidecar schema beside ``out``."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    events = out.with_name(out.stem + ".events.parquet")
    schema = out.with_name(out.stem + ".schema.json")
    decoded.decisions.write_parquet(out)
    decoded.events.write_parquet(events)
    sidecar = {
        "decisions": out.name,
        "events": events.name,
        "columns": decoded.columns,
        "layouts": {f"0x{k:08x}": json.loads(v.canonical_json()) for k, v in decoded.layouts.items()},
        "report": decoded.report(),
    }
    schema.write_text(json.dumps(sidecar, indent=1, default=str))
    return {"decisions": out, "events": events, "schema": schema}
