"""Downlink -> ledger: every decision, command event, gap; overrides and outcomes derived.

``pipeline ops ingest OUTBOX|PARQUET`` decodes packets with the ground decoder
(:func:`pipeline.downlink.decode.decode`) or reads the tables ``pipeline downlink decode``
wrote (``X.parquet`` beside ``X.events.parquet`` and ``X.schema.json``), then writes:

- a ``decisions`` row per decoded decision, keyed ``(layout_id, time_s, cycle)``; a row whose
  key columns did not arrive (its tier-0 packet was lost) cannot be keyed and is counted in
  the report as ``unkeyed`` (the decoder already lists the loss);
- a ``commands`` row per ``command`` event (autonomous, or approved: the event then names
  the operator), linked to its decision; a command naming another action than its decision
  is an ``overrides`` row (source ``event``);
- a ``gaps`` row per sequence gap the decoder found;
- an ``outcomes`` row per command: the lowest battery charge fraction and the highest wheel
  speed fraction over the next N decisions (``trust.outcome_decisions``), recomputed until all
  N have arrived;
- ground approvals recorded at review time are matched with their command event.

Idempotent: every insert skips rows whose key exists, so ingesting the same packets twice
changes nothing (and records no second ingest).

Hostile input never crashes an ingest and is never dropped silently: packets go through the
decoder (which lists what it cannot read); an event the ledger cannot take (a ``command``
without an integer cycle in range or an action, a detail that is not a JSON object, a time
that is not finite, an update acknowledgement whose version is out of range) and a gap entry
of a decoded table that is not one are counted by reason in :attr:`IngestReport.refused`; a
decoded table whose key columns have the wrong type is refused whole with a
:class:`~pipeline.ops.db.LedgerError` naming the column.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl
import sqlalchemy as sa

from pipeline.ops import db
from pipeline.ops.db import LedgerError, insert_ignore, utc_now

BATTERY = "battery_charge_fraction"
WHEEL = "wheel_speed_fraction"
_KEY = ("layout_id", "time_s", "cycle")
#: The ledger's integer columns are 64-bit signed (SQLite INTEGER, PostgreSQL BIGINT).
INT64 = (-(1 << 63), (1 << 63) - 1)
#: Longest action name a command row takes (the ledger's action column).
MAX_ACTION_CHARS = 64
#: [s] How far a command's decision time may be from the decoded decision's to link them.
LINK_TOLERANCE_S = 0.5


@dataclass
class IngestReport:
    """What one ingest read and what it added."""

    source: str
    decisions_read: int = 0
    decisions_new: int = 0
    unkeyed: int = 0
    commands_read: int = 0
    commands_new: int = 0
    overrides_new: int = 0
    approvals_matched: int = 0
    gaps_new: int = 0
    outcomes_updated: int = 0
    acks: int = 0
    lost_rows: dict[str, int] = field(default_factory=dict)
    refused: dict[str, int] = field(default_factory=dict)  # events and gap entries not taken
    ingest_id: int | None = None

    @property
    def changed(self) -> bool:
        return bool(self.decisions_new or self.commands_new or self.gaps_new
                    or self.overrides_new or self.approvals_matched or self.outcomes_updated
                    or self.acks)


@dataclass
class Tables:
    """Decoded downlink tables, from packets or from Parquet."""

    decisions: pl.DataFrame
    events: pl.DataFrame
    gaps: list[dict[str, Any]]
    lost_rows: dict[str, int]
    refused: dict[str, int] = field(default_factory=dict)  # what reading the source left out


def read_source(paths: list[Path], layouts: tuple = ()) -> Tables:
    """Decode outbox directories / packet files, or read one decoded Parquet table.

    ``layouts``: the flying bundle's downlink layouts (``PacketLayout``), for packets whose
    meta packets are not among ``paths`` (an ingest of one pass's new files).

    Raises:
        LedgerError: a path does not exist, or a Parquet table lacks its sidecar files.
    """
    for p in paths:
        if not Path(p).exists():
            raise LedgerError(f"ingest: {p}: no such file or directory")
    if len(paths) == 1 and Path(paths[0]).suffix == ".parquet":
        return _read_parquet(Path(paths[0]))
    from dataclasses import asdict

    from pipeline.downlink.decode import decode

    decoded = decode(paths, layouts=layouts)
    return Tables(decoded.decisions, decoded.events, [asdict(g) for g in decoded.gaps],
                  decoded.lost_rows())


def _read_parquet(path: Path) -> Tables:
    events = path.with_name(path.stem + ".events.parquet")
    schema = path.with_name(path.stem + ".schema.json")
    for p in (events, schema):
        if not p.exists():
            raise LedgerError(f"ingest: {path}: {p.name} is missing beside it (write the tables "
                              "with `pipeline downlink decode --out`)")
    try:
        report = json.loads(schema.read_text())["report"]  # RecursionError: caught below
        decisions, events_df = pl.read_parquet(path), pl.read_parquet(events)
        gaps, lost = report["gaps"], report.get("lost_rows", {})
        if not isinstance(gaps, list) or not isinstance(lost, dict):
            raise TypeError(f"report: gaps is {type(gaps).__name__}, lost_rows {type(lost).__name__}")
    except (OSError, ValueError, KeyError, TypeError, IndexError, RecursionError,
            pl.exceptions.PolarsError) as exc:
        raise LedgerError(f"ingest: {path}: cannot read the decoded tables: "
                          f"{type(exc).__name__}: {str(exc)[:300]}") from exc
    refused: dict[str, int] = {}
    lost_rows = {str(k): int(v) for k, v in lost.items() if _int64(v)}
    if len(lost_rows) < len(lost):
        _count(refused, "lost_rows entry of the schema JSON that is not a row count", len(lost) - len(lost_rows))
    _check_events(events_df, events)
    return Tables(decisions, events_df, gaps, lost_rows, refused)


def ingest(engine: sa.Engine, paths: list[Path], outcome_decisions: int,
           scales: dict[str, float] | None = None, layouts: tuple = ()) -> IngestReport:
    """Ingest downlink into the ledger (one transaction).

    Args:
        engine: The ledger's engine (:class:`pipeline.ops.ledger.Ledger`'s ``engine``).
        paths: Outbox directories or packet files, or one decoded ``.parquet`` table.
        outcome_decisions: N, the decisions after a command its outcome spans.
        scales: Observation component -> normalisation scale (the mission's observation spec),
            to read battery and wheel fractions back from the normalised observation.
        layouts: The bundle's downlink layouts (:func:`bundle_layouts`), for packets whose
            meta packets are elsewhere.
    """
    tables = read_source([Path(p) for p in paths], layouts)
    return ingest_tables(engine, tables, ", ".join(str(p) for p in paths), outcome_decisions,
                         scales)


def ingest_tables(engine: sa.Engine, tables: Tables, source: str, outcome_decisions: int,
                  scales: dict[str, float] | None = None) -> IngestReport:
    report = IngestReport(source, lost_rows=dict(tables.lost_rows), refused=dict(tables.refused))
    bundles = _run_versions(tables.events)
    rows, report.unkeyed = decision_rows(tables.decisions, bundles, scales or {})
    report.decisions_read = len(rows)
    layouts = _run_layouts(tables.decisions)
    with engine.connect() as conn:  # a run with events but no decisions in this batch
        fallback = conn.execute(sa.select(db.decisions.c.layout_id)
                                .order_by(db.decisions.c.time_s.desc()).limit(1)).scalar()
    if len(set(layouts.values())) == 1:
        fallback = next(iter(layouts.values()))
    cmds = command_rows(tables.events, layouts, fallback, report.refused)
    report.commands_read = len(cmds)
    gap_rows = _gap_rows(tables.gaps, report.refused)
    with engine.begin() as conn:
        ingest_id = conn.execute(db.ingests.insert().values(
            source=source, ingested_utc=utc_now(), decisions_new=0, commands_new=0,
            gaps_new=0)).inserted_primary_key[0]
        for r in rows:
            r["ingest_id"] = ingest_id
        for g in gap_rows:
            g["ingest_id"] = ingest_id
        for start in range(0, len(rows), 5000):  # bounded statements for the server drivers
            report.decisions_new += insert_ignore(conn, db.decisions, rows[start:start + 5000], _KEY)
        report.commands_new = insert_ignore(conn, db.commands, cmds, _KEY)
        report.gaps_new = insert_ignore(conn, db.gaps, gap_rows,
                                        ("apid", "after_seq", "before_seq", "after_time_s"))
        report.overrides_new, report.approvals_matched = _link_commands(conn)
        report.outcomes_updated = update_outcomes(conn, outcome_decisions)
        report.acks = _acknowledge(conn, tables.events, report.refused)
        if report.changed:
            conn.execute(db.ingests.update().where(db.ingests.c.id == ingest_id).values(
                decisions_new=report.decisions_new, commands_new=report.commands_new,
                gaps_new=report.gaps_new))
            report.ingest_id = int(ingest_id)
        else:  # nothing new: the ledger stays exactly as it was
            conn.execute(db.ingests.delete().where(db.ingests.c.id == ingest_id))
    return report


# -- rows ------------------------------------------------------------------------------------


def decision_rows(df: pl.DataFrame, bundles: dict[int, str], scales: dict[str, float],
                  ) -> tuple[list[dict[str, Any]], int]:
    """The ``decisions`` rows of a decoded table, and how many rows had no key."""
    if df.is_empty():
        return [], 0
    for col, ok in (("cycle", _is_int), ("time [s]", _is_number), ("layout_id", _is_int),
                    ("run", _is_int), ("action", _is_text), ("authority", _is_text),
                    ("approval", _is_text), ("problems", _is_text_list)):
        if col not in df.columns:
            if col in ("run", "action", "authority", "approval", "problems"):
                continue
            raise LedgerError(f"ingest: the decoded decisions have no {col!r} column "
                              f"(have {df.columns[:8]}...)")
        if not ok(df.schema[col]):
            raise LedgerError(f"ingest: the decoded decisions' column {col!r} is "
                              f"{df.schema[col]}, not what the decoder writes; refused whole")
    for col in df.columns:
        if col.startswith(("prob.", "obs.", "tlm.")) and not _is_number(df.schema[col]):
            raise LedgerError(f"ingest: the decoded decisions' column {col!r} is "
                              f"{df.schema[col]}, not a number; refused whole")
    keyed = df.filter(pl.col("cycle").is_not_null() & pl.col("time [s]").is_not_null()
                      & pl.col("layout_id").is_not_null() & pl.col("time [s]").is_finite())
    unkeyed = df.height - keyed.height
    probs = [c for c in keyed.columns if c.startswith("prob.")]
    obs = [c for c in keyed.columns if c.startswith("obs.") and c != "obs.basis"]
    tlm = [c for c in keyed.columns if c.startswith("tlm.")]
    obs_names = [_bare(c[4:]) for c in obs]
    battery = [i for i, n in enumerate(obs_names) if n == BATTERY]
    wheels = [i for i, n in enumerate(obs_names) if n.startswith(WHEEL + "[")]
    obs_scale = np.array([scales.get(n, 1.0) for n in obs_names])
    obs_mat = keyed.select(obs).to_numpy().astype(np.float64) if obs else np.zeros((keyed.height, 0))
    raw = obs_mat * obs_scale
    with np.errstate(invalid="ignore"):
        bat = raw[:, battery[0]] if battery else np.full(keyed.height, np.nan)
        wheel = (np.nanmax(np.abs(raw[:, wheels]), axis=1) if wheels
                 else np.full(keyed.height, np.nan))
    cols = {c: keyed[c].to_list() for c in ("cycle", "time [s]", "layout_id", "action",
                                            "authority", "approval", "problems", "run")
            if c in keyed.columns}
    prob_lists = {c[5:].rsplit(" [", 1)[0]: keyed[c].to_list() for c in probs}
    tlm_mat = keyed.select(tlm).to_numpy().astype(np.float64) if tlm else None
    out = []
    for i in range(keyed.height):
        run = cols.get("run", [0] * keyed.height)[i]
        out.append({
            "layout_id": int(cols["layout_id"][i]),
            "time_s": float(cols["time [s]"][i]),
            "cycle": int(cols["cycle"][i]),
            "bundle": bundles.get(run),
            "action": cols.get("action", [None] * keyed.height)[i],
            "authority": cols.get("authority", [None] * keyed.height)[i],
            "approval": cols.get("approval", ["none"] * keyed.height)[i] or "none",
            "probs": _json({a: v[i] for a, v in prob_lists.items()}),
            "observation": _json(dict(zip(obs_names, obs_mat[i].tolist(), strict=True))),
            "telemetry": _json(dict(zip((c[4:] for c in tlm), tlm_mat[i].tolist(), strict=True))
                               if tlm_mat is not None else {}),
            "problems": json.dumps(list(cols.get("problems", [[]] * keyed.height)[i] or [])),
            "battery_fraction": _finite(bat[i]),
            "wheel_fraction": _finite(wheel[i]),
        })
    return out, unkeyed


def command_rows(events: pl.DataFrame, layouts: dict[int, int],
                 fallback: int | None = None, refused: dict[str, int] | None = None,
                 ) -> list[dict[str, Any]]:
    """The ``commands`` rows of the ``command`` events (their run's layout keys them; a run
    without decisions in this batch takes ``fallback``, the ledger's latest layout). A command
    event that cannot be a row is counted by reason in ``refused``."""
    out: list[dict[str, Any]] = []
    refused = {} if refused is None else refused
    if events.is_empty():
        return out
    for e in events.filter(pl.col("kind") == "command").iter_rows(named=True):
        detail = _detail(e.get("detail"))
        layout = layouts.get(e.get("run"), fallback)
        why = None
        if not isinstance(detail, dict):
            why = "command event: its detail is not a JSON object"
        elif layout is None:
            why = "command event: no decision of its run to take the layout from"
        elif not _finite_number(e.get("time [s]")):
            why = "command event: no finite mission time"
        elif not (isinstance(detail.get("cycle"), int) and not isinstance(detail.get("cycle"), bool)
                  and _int64(detail["cycle"])):
            why = "command event: no cycle that is a 64-bit integer"
        elif not isinstance(detail.get("action"), str) or not 0 < len(detail["action"]) <= MAX_ACTION_CHARS:
            why = f"command event: no action name (text of 1 to {MAX_ACTION_CHARS} characters)"
        elif any(k in detail and detail[k] not in (None, "") and not isinstance(detail[k], str)
                 for k in ("approved_by", "operator")):
            why = "command event: its approver is not a name (text)"
        if why is not None:
            _count(refused, why)
            continue
        who = detail.get("approved_by") or detail.get("operator")
        # an approved command is keyed by its decision's time (``decided_s``), so it links to
        # the decision it carries out; an autonomous one has its decision's time already
        decided = detail.get("decided_s")
        t = float(decided) if who and _finite_number(decided) else float(e["time [s]"])
        out.append({"layout_id": layout, "time_s": t,
                    "cycle": int(detail["cycle"]), "action": detail["action"],
                    "approved_by": who[:200] if who else None})
    return out


def bundle_layouts(bundle: Path) -> tuple:
    """The downlink layout a bundle flies with (as ``pipeline downlink decode --bundle``)."""
    from flight_bundle import load_bundle
    from flight_bundle.downlink import config_for_bundle, layout_for_bundle

    b = load_bundle(bundle)
    return (layout_for_bundle(b, config_for_bundle(b)),)


def _run_versions(events: pl.DataFrame) -> dict[int, str]:
    """Per run, the runtime's version label from its ``start`` event."""
    out: dict[int, str] = {}
    if events.is_empty():
        return out
    for e in events.filter(pl.col("kind") == "start").iter_rows(named=True):
        detail = _detail(e.get("detail"))
        v = detail.get("version") if isinstance(detail, dict) else None
        if isinstance(v, str) and v:  # no version text names no bundle: the bundle stays null
            out.setdefault(e["run"], v[:80])
    return out


def _run_layouts(df: pl.DataFrame) -> dict[int, int]:
    """Per run, the layout of its decisions (the latest when a run holds several)."""
    if df.is_empty() or "run" not in df.columns:
        return {}
    last = (df.filter(pl.col("layout_id").is_not_null()).group_by("run")
            .agg(pl.col("layout_id").last()))
    return {int(r): int(lid) for r, lid in last.iter_rows()}


def _link_commands(conn) -> tuple[int, int]:
    """Link new commands to their decisions; record overrides, match ground approvals."""
    d, c, a, o = db.decisions, db.commands, db.approvals, db.overrides
    pairs = conn.execute(
        sa.select(c.c.id, d.c.id, c.c.action, d.c.action, c.c.approved_by)
        .join(d, sa.and_(d.c.layout_id == c.c.layout_id, d.c.cycle == c.c.cycle,
                         # the downlink quantises time (1 ms in lime); an approval's decided_s
                         # is the onboard float
                         sa.func.abs(d.c.time_s - c.c.time_s) < LINK_TOLERANCE_S))
        .where(c.c.decision_id.is_(None))).all()
    overrides = []
    for cmd_id, dec_id, commanded, decided, _who in pairs:
        conn.execute(c.update().where(c.c.id == cmd_id).values(decision_id=dec_id))
        if commanded != decided:
            overrides.append({"decision_id": dec_id, "commanded": commanded, "source": "event"})
    n_over = insert_ignore(conn, o, overrides, ("decision_id",))
    _verdicts(conn, [(r["decision_id"], "overridden") for r in overrides])
    matched = 0
    for app_id, cmd_id in conn.execute(
            sa.select(a.c.id, c.c.id).join(c, c.c.decision_id == a.c.decision_id)
            .where(a.c.command_id.is_(None))).all():
        conn.execute(a.update().where(a.c.id == app_id).values(command_id=cmd_id))
        matched += 1
    # an approved command whose approval the ledger never saw (made outside this ground)
    rows = conn.execute(
        sa.select(c.c.id, c.c.decision_id, c.c.approved_by).where(
            c.c.approved_by.is_not(None), c.c.decision_id.is_not(None),
            ~sa.exists().where(a.c.decision_id == c.c.decision_id),
            ~sa.exists().where(db.rejections.c.decision_id == c.c.decision_id))).all()
    for cmd_id, dec_id, who in rows:
        conn.execute(a.insert().values(decision_id=dec_id, operator=who, reviewed_utc=utc_now(),
                                       approval_file=None, command_id=cmd_id))
        matched += 1
    _verdicts(conn, [(dec_id, "approved") for _, dec_id, _ in rows])
    return n_over, matched


def _verdicts(conn, pairs: list[tuple[int, str]]) -> None:
    """The decisions' ``verdict`` column; an override outranks an approval or a rejection."""
    if pairs:
        d = db.decisions
        conn.execute(d.update().where(d.c.id == sa.bindparam("b_id"),
                                      sa.or_(d.c.verdict.is_(None), sa.bindparam("b_v") == "overridden"))
                     .values(verdict=sa.bindparam("b_v")),
                     [{"b_id": i, "b_v": v} for i, v in pairs])


#: The update events that say how an authority update fared, in the order they happen.
UPDATE_FATES = ("update_rejected", "update_accepted", "update_rolled_back", "update_confirmed")


def _acknowledge(conn, events: pl.DataFrame, refused: dict[str, int] | None = None) -> int:
    """Set each promotion's ``ack`` from the onboard events about its config update."""
    refused = {} if refused is None else refused
    if events.is_empty():
        return 0
    fates: dict[int, str] = {}
    for e in events.filter(pl.col("kind").is_in(UPDATE_FATES)).sort(
            "time [s]", nulls_last=True).iter_rows(named=True):
        detail = _detail(e.get("detail"))
        if not isinstance(detail, dict):
            _count(refused, "update event: its detail is not a JSON object")
            continue
        if detail.get("kind") != "config":
            continue  # another kind's update: no promotion to acknowledge
        version = detail.get("version")
        if not (isinstance(version, int) and not isinstance(version, bool) and _int64(version)):
            _count(refused, "config update event: no version that is a 64-bit integer")
            continue
        fates[version] = e["kind"]
    p = db.promotions
    changed = 0
    for version, fate in fates.items():
        res = conn.execute(p.update().where(p.c.update_version == version,
                                            sa.or_(p.c.ack.is_(None), p.c.ack != fate))
                           .values(ack=fate))
        changed += res.rowcount
    return changed


def update_outcomes(conn, n: int) -> int:
    """(Re)compute the outcome of every command whose outcome is not complete yet."""
    c, d, o = db.commands, db.decisions, db.outcomes
    todo = conn.execute(
        sa.select(c.c.id, c.c.time_s).outerjoin(o, o.c.command_id == c.c.id)
        .where(sa.or_(o.c.complete.is_(None), o.c.complete.is_(False)))
        .order_by(c.c.time_s)).all()
    if not todo:
        return 0
    t0 = min(t for _, t in todo)
    series = conn.execute(
        sa.select(d.c.time_s, d.c.battery_fraction, d.c.wheel_fraction)
        .where(d.c.time_s > t0).order_by(d.c.time_s, d.c.cycle)).all()
    times = np.array([r[0] for r in series], np.float64)
    bat = np.array([np.nan if r[1] is None else r[1] for r in series], np.float64)
    wheel = np.array([np.nan if r[2] is None else r[2] for r in series], np.float64)
    have = {r[0] for r in conn.execute(sa.select(o.c.command_id))}
    updated = 0
    for cmd_id, t in todo:
        i = int(np.searchsorted(times, t, side="right"))
        j = min(i + n, len(times))
        b, w = bat[i:j], wheel[i:j]
        values = {"decisions": j - i, "complete": j - i >= n,
                  "min_battery_fraction": _finite(np.nanmin(b)) if np.isfinite(b).any() else None,
                  "max_wheel_fraction": _finite(np.nanmax(w)) if np.isfinite(w).any() else None}
        if cmd_id in have:
            res = conn.execute(o.update().where(o.c.command_id == cmd_id,
                                                o.c.decisions != values["decisions"]).values(**values))
            updated += res.rowcount
        else:
            conn.execute(o.insert().values(command_id=cmd_id, **values))
            updated += 1
    return updated


_GAP_INTS = ("apid", "after_seq", "before_seq", "missing")


def _gap_rows(gaps: list[Any], refused: dict[str, int]) -> list[dict[str, Any]]:
    """The ``gaps`` rows of the decoder's gap list; an entry that is not a gap is counted."""
    out = []
    for g in gaps:
        try:
            row = {k: g[k] for k in ("apid", "stream", "after_seq", "before_seq", "missing",
                                     "after_time_s", "before_time_s")}
            ok = (all(isinstance(row[k], int) and not isinstance(row[k], bool) and _int64(row[k])
                      for k in _GAP_INTS) and isinstance(row["stream"], str)
                  and all(_finite_number(row[k]) for k in ("after_time_s", "before_time_s")))
        except (KeyError, TypeError, IndexError):
            ok = False
        if not ok:
            _count(refused, "gap entry that is not a gap (integer APID, counts; finite times)")
            continue
        row["stream"] = row["stream"][:32]
        row["after_time_s"], row["before_time_s"] = float(row["after_time_s"]), float(row["before_time_s"])
        out.append(row)
    return out


def _check_events(events: pl.DataFrame, path: Path) -> None:
    """A decoded events table must have the decoder's columns and types."""
    for col, ok in (("kind", _is_text), ("detail", _is_text), ("time [s]", _is_number), ("run", _is_int)):
        if col not in events.columns or not ok(events.schema[col]):
            got = events.schema.get(col, "missing")
            raise LedgerError(f"ingest: {path}: column {col!r} is {got}, not what the decoder "
                              "writes; refused whole")


def _detail(text: Any) -> Any:
    """An event's detail (JSON text) parsed; None when it is not JSON (or nests too deep)."""
    if not isinstance(text, str):
        return None
    try:
        return json.loads(text)
    except (ValueError, RecursionError):
        return None


def _count(refused: dict[str, int], why: str, n: int = 1) -> None:
    refused[why] = refused.get(why, 0) + n


def _int64(x: Any) -> bool:
    return isinstance(x, int) and not isinstance(x, bool) and INT64[0] <= x <= INT64[1]


def _finite_number(x: Any) -> bool:
    """A JSON number a float column takes (an int of any size is compared, never converted)."""
    if isinstance(x, bool) or not isinstance(x, int | float):
        return False
    return abs(x) < 1e300 if isinstance(x, int) else math.isfinite(x) and abs(x) < 1e300


def _is_int(dtype: Any) -> bool:
    return dtype.is_integer() or dtype == pl.Null


def _is_number(dtype: Any) -> bool:
    return dtype.is_numeric() or dtype == pl.Null


def _is_text(dtype: Any) -> bool:
    return dtype in (pl.String, pl.Null, pl.Categorical) or isinstance(dtype, pl.Enum)


def _is_text_list(dtype: Any) -> bool:
    return dtype == pl.Null or (isinstance(dtype, pl.List) and _is_text(dtype.inner))


def _bare(name: str) -> str:
    """``battery_charge_fraction [1]`` -> ``battery_charge_fraction``."""
    return name.rsplit(" [", 1)[0] if name.endswith("]") and " [" in name else name


def _finite(x: Any) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def _json(d: dict[str, Any]) -> str:
    """JSON with non-finite numbers as null (JSON has no NaN)."""
    return json.dumps({k: (v if not isinstance(v, float) or math.isfinite(v) else None)
                       for k, v in d.items()}, separators=(",", ":"))
