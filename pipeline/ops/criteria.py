"""The trust criteria weighed against the ledger's evidence: pure functions, no database.

:func:`evaluate` takes one action's :class:`Evidence` (gathered by
:meth:`pipeline.ops.ledger.Ledger.evidence`) and its :class:`schemas.trust.ActionTrust`, and
returns a :class:`Status`: each criterion with what it needs, what the ledger shows, whether it
holds and what is missing, plus the demotion flags. The evidence hash is the sha256 of the
canonical JSON of exactly the rows the verdict was computed from (:func:`evidence_hash`), so
an audit replays a promotion by re-reading those rows and hashing them again.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, field
from typing import Any

from schemas.trust import ActionTrust, DemoteWhen

DAY_S = 86400.0


@dataclass(frozen=True)
class Review:
    """One reviewed recommendation: the decision and the operator's verdict on it."""

    decision_id: int
    layout_id: int
    time_s: float
    cycle: int
    verdict: str  # "approved", "rejected" or "overridden"


@dataclass(frozen=True)
class Outcome:
    """One command's outcome over the next N decisions."""

    command_id: int
    time_s: float
    min_battery_fraction: float | None
    max_wheel_fraction: float | None


#: Most recent verdicts a :class:`Tally` keeps (the longest rejection streak it can see).
STREAK_MAX = 64


@dataclass(frozen=True)
class Tally:
    """The evidence summarised: what the criteria need, without every row (fast status).

    Attributes:
        counts: Verdict -> reviews with it.
        rejection_times_s: [s] Mission times of the rejected decisions.
        last_verdicts: The most recent verdicts, oldest first (at most :data:`STREAK_MAX`).
    """

    counts: dict[str, int]
    rejection_times_s: tuple[float, ...]
    last_verdicts: tuple[str, ...]


@dataclass(frozen=True)
class Evidence:
    """What the ledger holds about one action since its phase began.

    Attributes:
        action: The action name.
        phase: ``recommend`` or ``autonomous`` (from the bundle and the promotions).
        latest_s: [s] Mission time of the ledger's latest decision ("now").
        phase_start_s: [s] Mission time the current phase began (first recommendation of
            the action, or its last promotion or demotion); None: never recommended.
        reviews: The reviewed recommendations since the phase began, oldest first (empty
            with a ``tally``: then no evidence hash is computed).
        outcomes: Outcomes of the action's commands since the phase began.
        gate_passed: The flying bundle passed its validation gate (None: not known).
        tally: The reviews summarised by the database instead of listed.
    """

    action: str
    phase: str
    latest_s: float | None
    phase_start_s: float | None
    reviews: tuple[Review, ...] = ()
    outcomes: tuple[Outcome, ...] = ()
    gate_passed: bool | None = None
    tally: Tally | None = None

    def counted(self) -> Tally:
        """The verdict counts: the ``tally`` (a summary the database counted), else from the
        review rows."""
        if self.tally is not None:
            return self.tally
        verdicts = [r.verdict for r in self.reviews]
        return Tally({v: verdicts.count(v) for v in ("approved", "rejected", "overridden")},
                     tuple(r.time_s for r in self.reviews if r.verdict == "rejected"),
                     tuple(verdicts[-STREAK_MAX:]))

    def canonical(self) -> dict[str, Any]:
        return {"action": self.action, "phase": self.phase, "latest_s": self.latest_s,
                "phase_start_s": self.phase_start_s, "gate_passed": self.gate_passed,
                "reviews": [[r.decision_id, r.layout_id, r.time_s, r.cycle, r.verdict]
                            for r in self.reviews]}


@dataclass(frozen=True)
class Criterion:
    """One criterion: its name, what it needs, what the ledger shows, and what is missing."""

    name: str
    needed: str
    have: str
    holds: bool
    missing: str = ""

    def __post_init__(self) -> None:
        if self.holds:  # nothing is missing from a criterion that holds
            object.__setattr__(self, "missing", "")


@dataclass(frozen=True)
class Status:
    """One action's standing."""

    action: str
    phase: str
    criteria: tuple[Criterion, ...]
    demote_flags: tuple[str, ...]
    evidence_hash: str
    has_criteria: bool = True
    counts: dict[str, int] = field(default_factory=dict)

    @property
    def eligible(self) -> bool:
        """Every criterion holds (and the mission declares criteria for the action)."""
        return self.has_criteria and all(c.holds for c in self.criteria)

    @property
    def missing(self) -> list[str]:
        return [f"{c.name}: {c.missing}" for c in self.criteria if not c.holds]

    def to_json(self) -> dict[str, Any]:
        out = asdict(self)
        out["eligible"], out["missing"] = self.eligible, self.missing
        return out


def evidence_hash(evidence: Evidence, criteria: ActionTrust | None) -> str:
    """sha256 (hex) of the evidence rows and the criteria they were weighed against."""
    body = {"evidence": evidence.canonical(),
            "criteria": criteria.model_dump(mode="json") if criteria else None}
    text = json.dumps(body, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def evaluate(evidence: Evidence, criteria: ActionTrust | None, demote: DemoteWhen) -> Status:
    """One action's criteria and demotion flags against its evidence."""
    tally = evidence.counted()
    counts = {v: tally.counts.get(v, 0) for v in ("approved", "rejected", "overridden")}
    counts["reviewed"] = sum(counts.values())
    flags = _demote_flags(evidence, demote, list(tally.last_verdicts))
    digest = "" if evidence.tally is not None else evidence_hash(evidence, criteria)
    if criteria is None:
        none = Criterion("trust", "a trust: entry for this action", "none", False,
                         "the mission file declares no criteria for it (trust.actions)")
        return Status(evidence.action, evidence.phase, (none,), flags, digest, False, counts)
    return Status(evidence.action, evidence.phase,
                  tuple(_criteria(evidence, criteria, counts, tally)), flags, digest, True, counts)


def _criteria(ev: Evidence, c: ActionTrust, counts: dict[str, int], tally: Tally):
    reviewed = counts["reviewed"]
    yield Criterion("min_reviewed", f">= {c.min_reviewed}", str(reviewed),
                    reviewed >= c.min_reviewed,
                    f"{c.min_reviewed - reviewed} more reviewed recommendations")
    agreement = counts["approved"] / reviewed if reviewed else None
    have = f"{agreement:.4f} ({counts['approved']}/{reviewed})" if agreement is not None else "none"
    ok = agreement is not None and agreement >= c.min_agreement
    if agreement is None:
        short = "no reviewed recommendations yet"
    else:  # approvals needed in a row to reach the share: (a + k) / (n + k) >= m
        k = 0 if ok else _approvals_to_reach(counts["approved"], reviewed, c.min_agreement)
        short = f"agreement {agreement:.4f} < {c.min_agreement}" + (
            f" ({k} approvals in a row would reach it)" if k is not None else
            " (unreachable by approvals alone)")
    yield Criterion("min_agreement", f">= {c.min_agreement}", have, ok, short)
    limit = c.max_rejections_last
    days = limit.window / DAY_S
    since = float("inf") if ev.latest_s is None else ev.latest_s - limit.window
    recent = sum(1 for t in tally.rejection_times_s if t >= since)
    yield Criterion("max_rejections_last", f"<= {limit.count} in {days:g} day", str(recent),
                    recent <= limit.count,
                    f"{recent - limit.count} rejections too many in the last {days:g} day")
    known = ev.latest_s is not None and ev.phase_start_s is not None
    spent = (ev.latest_s - ev.phase_start_s) / DAY_S if known else 0.0  # type: ignore[operator]
    yield Criterion("min_days_recommend", f">= {c.min_days_recommend:g} day", f"{spent:.2f} day",
                    spent >= c.min_days_recommend,
                    f"{c.min_days_recommend - spent:.2f} more day in recommend")
    if c.requires_gate:
        gate = {True: "passed", False: "failed", None: "unknown"}[ev.gate_passed]
        why = ("the bundle failed its validation gate" if ev.gate_passed is False else
               "the bundle's validation gate is not known (pass --bundle)")
        yield Criterion("requires_gate", "passed", gate, ev.gate_passed is True, why)


def _approvals_to_reach(approved: int, reviewed: int, share: float) -> int | None:
    if share >= 1.0:
        return None if approved < reviewed else 0
    k = math.ceil((share * reviewed - approved) / (1.0 - share) - 1e-9)  # float noise
    return max(0, k)


def _demote_flags(ev: Evidence, d: DemoteWhen, verdicts: list[str]) -> tuple[str, ...]:
    flags = []
    for o in ev.outcomes:
        if o.min_battery_fraction is not None and o.min_battery_fraction < d.battery_below:
            flags.append(f"command {o.command_id} at t={o.time_s:g} s: battery "
                         f"{o.min_battery_fraction:.3f} < {d.battery_below} within the outcome window")
        if o.max_wheel_fraction is not None and o.max_wheel_fraction > d.wheel_above:
            flags.append(f"command {o.command_id} at t={o.time_s:g} s: wheel "
                         f"{o.max_wheel_fraction:.3f} > {d.wheel_above} within the outcome window")
    streak = 0
    for v in reversed(verdicts):
        if v != "rejected":
            break
        streak += 1
    if streak >= d.rejection_streak:
        flags.append(f"{streak} rejections in a row (limit {d.rejection_streak})")
    return tuple(flags)
