"""The ledger's API: what the CLI and the operator console read and write.

``Ledger.open(ops_dir)`` (or ``Ledger(url)``) opens the database and migrates it. Reads:
:meth:`Ledger.pending` (recommendations nobody reviewed yet), :meth:`Ledger.decision`,
:meth:`Ledger.timeline`, :meth:`Ledger.phases`, :meth:`Ledger.evidence` and
:meth:`Ledger.per_action_status` (the criteria, :mod:`pipeline.ops.criteria`). Writes:
:meth:`Ledger.record_review` (an operator's approval or rejection, with the reason),
:meth:`Ledger.record_promotion`, :meth:`Ledger.add_operator`. Ingest lives in
:mod:`pipeline.ops.ingest`.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import sqlalchemy as sa

from pipeline.ops import db
from pipeline.ops.criteria import STREAK_MAX, Evidence, Outcome, Review, Status, Tally, evaluate
from pipeline.ops.db import LedgerError, utc_now
from pipeline.ops.ingest import IngestReport
from pipeline.ops.ingest import ingest as ingest_paths

PHASES = ("recommend", "autonomous")
VERDICTS = ("approve", "reject")


class Ledger:
    """One mission's operations database.

    Args:
        url: SQLAlchemy database URL (``sqlite:///path``, ``postgresql+psycopg://...``).
    """

    def __init__(self, url: str):
        self.url = url
        self.engine = db.connect(url)

    @classmethod
    def open(cls, ops_dir: Path | None = None, url: str | None = None) -> Ledger:
        """The ledger at ``url``, ``$CUBESAT_LEDGER_URL``, or ``<ops_dir>/ledger.sqlite``."""
        return cls(db.url_for(ops_dir, url))

    def close(self) -> None:
        self.engine.dispose()

    def ingest(self, paths: Iterable[Path], outcome_decisions: int,
               scales: dict[str, float] | None = None, layouts: tuple = ()) -> IngestReport:
        """Ingest outboxes / packet files or one decoded Parquet table (:mod:`.ingest`)."""
        return ingest_paths(self.engine, list(paths), outcome_decisions, scales, layouts)

    # -- reads ---------------------------------------------------------------------------

    def latest_time_s(self) -> float | None:
        """[s] Mission time of the latest decision in the ledger ("now" for every window)."""
        with self.engine.connect() as conn:
            return conn.execute(sa.select(sa.func.max(db.decisions.c.time_s))).scalar()

    def counts(self) -> dict[str, int]:
        """Rows per table (the ledger's size at a glance; also what a test compares)."""
        with self.engine.connect() as conn:
            return {t.name: conn.execute(sa.select(sa.func.count()).select_from(t)).scalar_one()
                    for t in db._V1}

    def pending(self, limit: int = 100, action: str | None = None) -> list[dict[str, Any]]:
        """Recommendations awaiting an operator (no approval, rejection or override), newest
        first: each a decision dict (:meth:`decision`'s keys) plus ``superseded`` (a later
        decision exists, so the runtime would refuse an approval of it as stale)."""
        d = db.decisions
        q = (sa.select(d).where(d.c.authority == "recommend", d.c.verdict.is_(None),
                                d.c.approval == "pending")
             .order_by(d.c.time_s.desc(), d.c.cycle.desc()).limit(limit))
        if action is not None:
            q = q.where(d.c.action == action)
        with self.engine.connect() as conn:
            rows = [_decision(r) for r in conn.execute(q).mappings()]
            latest = conn.execute(sa.select(sa.func.max(d.c.time_s))).scalar()
        for r in rows:
            r["superseded"] = latest is not None and r["time_s"] < latest
        return rows

    def decision(self, decision_id: int) -> dict[str, Any]:
        """One decision with its review, override and command, if any.

        Raises:
            LedgerError: no such decision.
        """
        d = db.decisions
        with self.engine.connect() as conn:
            row = conn.execute(sa.select(d).where(d.c.id == decision_id)).mappings().first()
            if row is None:
                raise LedgerError(f"ledger: no decision {decision_id}")
            out = _decision(row)
            out["review"] = _review_of(conn, decision_id)
            cmd = conn.execute(sa.select(db.commands).where(
                db.commands.c.decision_id == decision_id)).mappings().first()
            out["command"] = dict(cmd) if cmd else None
        return out

    def timeline(self, limit: int = 200, since_s: float | None = None,
                 until_s: float | None = None) -> list[dict[str, Any]]:
        """The ledger's recent history, newest first: decisions (with their verdict),
        commands, gaps and promotions, each ``{"kind", "time_s", ...}``."""
        d, c, g, p = db.decisions, db.commands, db.gaps, db.promotions

        def window(col):
            cond = sa.true()
            if since_s is not None:
                cond = sa.and_(cond, col >= since_s)
            if until_s is not None:
                cond = sa.and_(cond, col <= until_s)
            return cond

        verdict = d.c.verdict
        with self.engine.connect() as conn:
            items = [
                {"kind": "decision", "time_s": r.time_s, "id": r.id, "cycle": r.cycle,
                 "action": r.action, "authority": r.authority, "approval": r.approval,
                 "verdict": r.verdict}
                for r in conn.execute(
                    sa.select(d.c.id, d.c.time_s, d.c.cycle, d.c.action, d.c.authority,
                              d.c.approval, verdict.label("verdict"))
                    .where(window(d.c.time_s)).order_by(d.c.time_s.desc()).limit(limit))]
            items += [{"kind": "command", "time_s": r.time_s, "id": r.id, "cycle": r.cycle,
                       "action": r.action, "approved_by": r.approved_by}
                      for r in conn.execute(sa.select(c).where(window(c.c.time_s))
                                            .order_by(c.c.time_s.desc()).limit(limit))]
            items += [{"kind": "gap", "time_s": r.after_time_s, "id": r.id, "apid": r.apid,
                       "stream": r.stream, "missing": r.missing, "until_s": r.before_time_s}
                      for r in conn.execute(sa.select(g).where(window(g.c.after_time_s))
                                            .order_by(g.c.after_time_s.desc()).limit(limit))]
            items += [{"kind": "promotion", "time_s": r.mission_time_s, "id": r.id,
                       "action": r.action, "phase": r.phase, "operator": r.operator,
                       "evidence_hash": r.evidence_hash}
                      for r in conn.execute(sa.select(p).where(window(p.c.mission_time_s))
                                            .order_by(p.c.mission_time_s.desc()).limit(limit))]
        items.sort(key=lambda x: (x["time_s"], x["kind"] == "command"), reverse=True)
        return items[:limit]

    def promotions(self, action: str | None = None) -> list[dict[str, Any]]:
        """Every promotion and demotion, oldest first."""
        p = db.promotions
        q = sa.select(p).order_by(p.c.id)
        if action is not None:
            q = q.where(p.c.action == action)
        with self.engine.connect() as conn:
            return [dict(r) for r in conn.execute(q).mappings()]

    def phases(self, actions: Iterable[str], authority: Any = None) -> dict[str, str]:
        """Each action's phase: its latest promotion or demotion in the ledger, else the
        bundle's authority (``AuthoritySettings``; None: ``recommend``)."""
        out = {a: (authority.of(a) if authority is not None else "recommend") for a in actions}
        for row in self.promotions():
            if row["action"] in out:
                out[row["action"]] = row["phase"]
        return out

    def evidence(self, action: str, phase: str, gate_passed: bool | None = None,
                 rows: bool = True) -> Evidence:
        """What the ledger holds about ``action`` since its current phase began.

        ``rows``: list every reviewed decision (what the evidence hash covers; promotion and
        audit need it); False: only the database's summary (:class:`Tally`), for a fast status.
        """
        d, c, o, p = db.decisions, db.commands, db.outcomes, db.promotions
        with self.engine.connect() as conn:
            latest = conn.execute(sa.select(sa.func.max(d.c.time_s))).scalar()
            last = conn.execute(sa.select(sa.func.max(p.c.mission_time_s))
                                .where(p.c.action == action)).scalar()
            first = conn.execute(sa.select(sa.func.min(d.c.time_s)).where(
                d.c.action == action, d.c.authority == "recommend")).scalar()
            start = last if last is not None else first
            mine = [d.c.action == action, d.c.authority == "recommend", d.c.verdict.is_not(None)]
            if start is not None:
                mine.append(d.c.time_s >= start)
            q = (sa.select(c.c.id, c.c.time_s, o.c.min_battery_fraction, o.c.max_wheel_fraction)
                 .join(o, o.c.command_id == c.c.id)
                 .where(c.c.action == action, c.c.approved_by.is_(None)).order_by(c.c.time_s))
            if start is not None:
                q = q.where(c.c.time_s >= start)
            outcomes = tuple(Outcome(*r) for r in conn.execute(q))
            if rows:
                q = (sa.select(d.c.id, d.c.layout_id, d.c.time_s, d.c.cycle, d.c.verdict)
                     .where(*mine).order_by(d.c.time_s, d.c.cycle, d.c.id))
                reviews = tuple(Review(*r) for r in conn.execute(q).all())
                return Evidence(action, phase, latest, start, reviews, outcomes, gate_passed)
            counts = dict(conn.execute(sa.select(d.c.verdict, sa.func.count())
                                       .where(*mine).group_by(d.c.verdict)).all())
            rejected = tuple(t for (t,) in conn.execute(
                sa.select(d.c.time_s).where(*mine, d.c.verdict == "rejected")))
            last_v = [v for (v,) in conn.execute(
                sa.select(d.c.verdict).where(*mine)
                .order_by(d.c.time_s.desc()).limit(STREAK_MAX))]  # walks (action, time_s)
        tally = Tally(counts, rejected, tuple(reversed(last_v)))
        return Evidence(action, phase, latest, start, (), outcomes, gate_passed, tally)

    def per_action_status(self, trust: Any, actions: Iterable[str], authority: Any = None,
                          gate_passed: bool | None = None, rows: bool = True) -> list[Status]:
        """Per action: its phase, each criterion against the evidence, the demotion flags.

        Args:
            trust: The mission's :class:`schemas.trust.Trust`.
            actions: The bundle's action names, in policy order.
            authority: The bundle's ``AuthoritySettings`` (the phase before any promotion).
            gate_passed: The flying bundle passed its validation gate (None: not known).
            rows: Read every reviewed decision and hash the evidence; False: the database's
                counts only (the same verdicts, ``evidence_hash`` empty; for a page that
                must load fast).
        """
        actions = list(actions)
        phases = self.phases(actions, authority)
        return [evaluate(self.evidence(a, phases[a], gate_passed, rows), trust.actions.get(a),
                         trust.demote_when) for a in actions]

    def verdicts(self, decision_ids: Iterable[int]) -> dict[int, str]:
        """The current verdict (``approved``/``rejected``/``overridden``) of each decision that
        has one."""
        ids = list(decision_ids)
        d = db.decisions
        out: dict[int, str] = {}
        with self.engine.connect() as conn:
            for start in range(0, len(ids), 500):
                q = sa.select(d.c.id, d.c.verdict).where(d.c.id.in_(ids[start:start + 500]))
                out.update({i: v for i, v in conn.execute(q) if v is not None})
        return out

    def operator_hash(self, name: str) -> str | None:
        """The stored password hash of operator ``name`` (None: no such operator)."""
        with self.engine.connect() as conn:
            return conn.execute(sa.select(db.operators.c.password_hash)
                                .where(db.operators.c.name == name)).scalar()

    # -- writes --------------------------------------------------------------------------

    def record_review(self, decision_id: int, verdict: str, operator: str, reason: str = "",
                      approval_file: str | None = None) -> dict[str, Any]:
        """Record an operator's verdict on one recommendation.

        Args:
            decision_id: The decision (``decisions.id``).
            verdict: ``approve`` or ``reject``.
            operator: Who decided.
            reason: Why (required for a rejection).
            approval_file: The signed approval drop-in written for an approval, if any.

        Raises:
            LedgerError: no such decision, not a pending recommendation, already reviewed,
                a rejection without a reason, or an unknown verdict.
        """
        return self.record_reviews([(decision_id, verdict, reason, approval_file)], operator)[0]

    def record_reviews(self, reviews: Iterable[tuple[int, str, str, str | None]],
                       operator: str) -> list[dict[str, Any]]:
        """Record a pass's verdicts by one operator, all or none (one transaction).

        Args:
            reviews: ``(decision_id, verdict, reason, approval_file)`` each.
            operator: Who decided.

        Raises:
            LedgerError: as :meth:`record_review`, for the first review that fails (then
                nothing is recorded).
        """
        with self.engine.begin() as conn:
            return _record_all(conn, operator, list(reviews))

    def record_promotion(self, action: str, phase: str, operator: str, evidence_hash: str,
                         evidence: dict[str, Any], reason: str, update_dir: str | None = None,
                         update_version: int | None = None) -> int:
        """Record a promotion (``phase`` ``autonomous``) or demotion (``recommend``)."""
        if phase not in PHASES:
            raise LedgerError(f"promotion: phase: expected one of {list(PHASES)}, got {phase!r}")
        with self.engine.begin() as conn:
            latest = conn.execute(sa.select(sa.func.max(db.decisions.c.time_s))).scalar()
            res = conn.execute(db.promotions.insert().values(
                action=action, phase=phase, operator=operator, decided_utc=utc_now(),
                mission_time_s=float(latest or 0.0), evidence_hash=evidence_hash,
                evidence=json.dumps(evidence, sort_keys=True), reason=reason,
                update_dir=update_dir, update_version=update_version))
            return int(res.inserted_primary_key[0])

    def add_operator(self, name: str, password_hash: str, replace: bool = False) -> None:
        """Store an operator's password hash (the console hashes; the ledger never sees the
        password).

        Raises:
            LedgerError: the operator exists and ``replace`` is False.
        """
        o = db.operators
        with self.engine.begin() as conn:
            if conn.execute(sa.select(o.c.name).where(o.c.name == name)).first() is not None:
                if not replace:
                    raise LedgerError(f"operator {name!r} exists; hint: pass --replace")
                conn.execute(o.update().where(o.c.name == name).values(password_hash=password_hash))
                return
            conn.execute(o.insert().values(name=name, password_hash=password_hash,
                                           created_utc=utc_now()))


# -- helpers ---------------------------------------------------------------------------------


def _record_all(conn, operator: str, reviews: list[tuple]) -> list[dict[str, Any]]:
    """Check every review first, then write them all (approvals, rejections, verdicts)."""
    if not operator.strip():
        raise LedgerError("review: operator: expected a name, got nothing")
    d, c = db.decisions, db.commands
    ids = [int(r[0]) for r in reviews]
    rows: dict[int, Any] = {}
    commands: dict[int, int] = {}
    for start in range(0, len(ids), 500):
        part = ids[start:start + 500]
        rows.update({r.id: r for r in conn.execute(
            sa.select(d.c.id, d.c.action, d.c.authority, d.c.verdict).where(d.c.id.in_(part)))})
        commands.update({dec: cid for cid, dec in conn.execute(
            sa.select(c.c.id, c.c.decision_id).where(c.c.decision_id.in_(part)))})
    now, seen = utc_now(), set()
    approvals, rejections = [], []
    for decision_id, verdict, reason, approval_file in reviews:
        if verdict not in VERDICTS:
            raise LedgerError(f"review: verdict: expected one of {list(VERDICTS)}, got {verdict!r}")
        if verdict == "reject" and not (reason or "").strip():
            raise LedgerError(f"review of decision {decision_id}: a rejection needs a reason")
        row = rows.get(int(decision_id))
        if row is None:
            raise LedgerError(f"review: no decision {decision_id}")
        if row.authority != "recommend":
            raise LedgerError(
                f"review of decision {decision_id}: action {row.action!r} was "
                f"{row.authority or 'not recommended (no action)'}, nothing to approve")
        if row.verdict is not None or decision_id in seen:
            done = _review_of(conn, decision_id) or {"verdict": "reviewed in this batch"}
            raise LedgerError(f"review of decision {decision_id}: already {done['verdict']} "
                              f"by {done.get('operator') or 'the spacecraft'}")
        seen.add(decision_id)
        if verdict == "approve":
            approvals.append({"decision_id": decision_id, "operator": operator, "reviewed_utc": now,
                              "approval_file": approval_file,
                              "command_id": commands.get(int(decision_id))})
        else:
            rejections.append({"decision_id": decision_id, "operator": operator,
                               "reason": reason, "reviewed_utc": now})
    if approvals:
        conn.execute(db.approvals.insert(), approvals)
    if rejections:
        conn.execute(db.rejections.insert(), rejections)
    set_verdicts(conn, [(a["decision_id"], "approved") for a in approvals]
                 + [(r["decision_id"], "rejected") for r in rejections])
    if len(reviews) <= 100:  # one pass of the console: hand the rows back
        return [_review_of(conn, int(r[0])) for r in reviews]
    return [{"decision_id": int(r[0]), "verdict": "approved" if r[1] == "approve" else "rejected",
             "operator": operator} for r in reviews]


def set_verdicts(conn, pairs: list[tuple[int, str]]) -> None:
    """Write each decision's ``verdict`` column (``approved``, ``rejected``, ``overridden``)."""
    if pairs:
        conn.execute(db.decisions.update().where(db.decisions.c.id == sa.bindparam("b_id"))
                     .values(verdict=sa.bindparam("b_v")),
                     [{"b_id": i, "b_v": v} for i, v in pairs])


def _decision(row) -> dict[str, Any]:
    out = dict(row)
    for key in ("probs", "observation", "telemetry", "problems"):
        out[key] = json.loads(out[key])
    return out


def _review_of(conn, decision_id: int) -> dict[str, Any] | None:
    for table, verdict in ((db.overrides, "overridden"), (db.rejections, "rejected"),
                           (db.approvals, "approved")):
        row = conn.execute(sa.select(table).where(table.c.decision_id == decision_id)).mappings().first()
        if row is not None:
            return {"verdict": verdict, **dict(row)}
    return None
