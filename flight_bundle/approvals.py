"""Operators' approvals of pending recommendations: the table of recent decisions and the rules.

Every cycle whose action has authority ``recommend`` leaves a pending decision (cycle -> time,
action) in :class:`PendingDecisions`, a table of the most recent ``max_pending`` of them. An
approval (``schemas.update.Approval``, carried by a signed ``approval`` update) is judged by
:func:`judge` against that table. It is accepted, and the runtime commands its action, only if
it is

1. not a **duplicate**: its id was not received before (ids are remembered in the state
   directory, ``max_seen`` of them), and no other approval already commanded the same standing
   recommendation;
2. by the **operator** whose key signed the file;
3. not **expired**: the newest mission time the runtime has seen is not past its
   ``expires_s``, and ``expires_s`` is at most ``max_lifetime_s`` after the decision;
4. for an action whose authority is ``recommend`` (**not_recommend** otherwise: an
   autonomous action is commanded by the runtime itself);
5. for a decision the runtime made (**unknown** otherwise: never made, older than the table
   reaches, or made before a restart) with the same time and action (**mismatch**);
6. not **stale**: no newer decision recommended another action since. Consecutive decisions
   recommending the same action form one *standing recommendation* (a run); approving any
   decision of the current run commands its action once, and a decision of an earlier run is
   superseded.

The reason codes (bold) are what the ``approval_refused`` event carries.
"""

from __future__ import annotations

from collections import ChainMap, OrderedDict
from collections.abc import Container, Mapping, Sequence
from dataclasses import dataclass

from schemas.bundle import AuthoritySettings
from schemas.update import Approval, ApprovalSettings

#: The reason codes of a refused approval, in the order the rules are checked.
REASONS = ("duplicate", "operator", "expired", "not_recommend", "unknown", "mismatch", "stale")


@dataclass(frozen=True)
class Verdict:
    """What became of one approval.

    Attributes:
        approval: The approval judged.
        accepted: True when its action is to be commanded.
        reason: A code of :data:`REASONS` (empty when accepted).
        why: One line for the operators.
    """

    approval: Approval
    accepted: bool
    reason: str = ""
    why: str = ""


class PendingDecisions:
    """The most recent ``recommend`` decisions and the runs of equal recommendations.

    Args:
        size: How many decisions are kept (``ApprovalSettings.max_pending``).
    """

    def __init__(self, size: int):
        self.size = size
        #: cycle -> (time_s, action, run)
        self._table: OrderedDict[int, tuple[float, str, int]] = OrderedDict()
        #: The current run: its number and action (None before the first decision).
        self.run = 0
        self.run_action: str | None = None
        self.run_cycle: int | None = None
        #: run -> id of the approval that commanded it (bounded like the table).
        self.commanded: OrderedDict[int, str] = OrderedDict()

    def __len__(self) -> int:
        return len(self._table)

    def note(self, decision: Mapping[str, object]) -> None:
        """Take one cycle's decision record (called every cycle; cheap)."""
        action = decision["action"]
        if action is None:  # a refused record decides nothing and supersedes nothing
            return
        if action != self.run_action:
            self.run += 1
            self.run_action = action  # type: ignore[assignment]
            self.run_cycle = decision["cycle"]  # type: ignore[assignment]
        if decision["approval"] == "pending":
            table = self._table
            table[decision["cycle"]] = (decision["time_s"], action, self.run)  # type: ignore[index]
            if len(table) > self.size:
                table.popitem(last=False)

    def get(self, cycle: int) -> tuple[float, str, int] | None:
        return self._table.get(cycle)

    def mark_commanded(self, run: int, approval_id: str) -> None:
        self.commanded[run] = approval_id
        while len(self.commanded) > self.size:
            self.commanded.popitem(last=False)

    def resize(self, size: int) -> None:
        """Keep at most ``size`` decisions from now on (the oldest go first)."""
        self.size = size
        while len(self._table) > size:
            self._table.popitem(last=False)


def judge_file(approvals: Sequence[Approval], *, table: PendingDecisions,
               seen: Container[str], signer: str, now_s: float | None,
               authority: AuthoritySettings, settings: ApprovalSettings) -> list[Verdict]:
    """Judge a file's approvals in order, as if each accepted one were already commanded (a
    second approval of the same standing recommendation is a duplicate); changes nothing."""
    ids: set[str] = set()
    runs: dict[int, str] = {}
    commanded = ChainMap(runs, table.commanded)
    verdicts = []
    for a in approvals:
        v = judge(a, table=table, seen=_Either(ids, seen), signer=signer, now_s=now_s,
                  authority=authority, settings=settings, commanded=commanded)
        ids.add(a.id)
        if v.accepted:
            runs[table.get(a.cycle)[2]] = a.id  # type: ignore[index]
        verdicts.append(v)
    return verdicts


class _Either:
    def __init__(self, *sets: Container[str]):
        self.sets = sets

    def __contains__(self, item: object) -> bool:
        return any(item in s for s in self.sets)


def judge(approval: Approval, *, table: PendingDecisions, seen: Container[str], signer: str,
          now_s: float | None, authority: AuthoritySettings, settings: ApprovalSettings,
          commanded: Mapping[int, str] | None = None) -> Verdict:
    """Judge one approval by the rules of the module docstring (changes nothing).

    Args:
        approval: The approval.
        table: The runtime's pending decisions.
        seen: Approval ids received before.
        signer: The operator whose key signed the file.
        now_s: [s] The newest mission time the runtime has seen (None: no valid record yet).
        authority: The authority settings in force.
        settings: The approval settings in force.
        commanded: Run -> approval id of the runs commanded (default ``table.commanded``).
    """
    a = approval
    if commanded is None:
        commanded = table.commanded

    def refuse(reason: str, why: str) -> Verdict:
        return Verdict(a, False, reason, why)

    if a.id in seen:
        return refuse("duplicate", f"approval {a.id} was received before (a replay)")
    if a.operator != signer:
        return refuse("operator", f"approval names operator {a.operator!r}, the file is signed "
                                  f"by {signer!r}")
    if a.expires_s - a.time_s > settings.max_lifetime_s:
        return refuse("expired", f"expires {a.expires_s - a.time_s:g} s after the decision, more "
                                 f"than max_lifetime_s {settings.max_lifetime_s:g} s")
    if now_s is not None and now_s > a.expires_s:
        return refuse("expired", f"expired at mission time {a.expires_s:g} s, now {now_s:g} s")
    if authority.of(a.action) != "recommend":
        return refuse("not_recommend", f"{a.action!r} is {authority.of(a.action)}: the runtime "
                                       "commands it itself, an approval is not needed")
    entry = table.get(a.cycle)
    if entry is None:
        return refuse("unknown", f"no pending decision of cycle {a.cycle} among the last "
                                 f"{table.size} (never made, older, or made before a restart)")
    time_s, action, run = entry
    if abs(time_s - a.time_s) > settings.time_tolerance_s or action != a.action:
        return refuse("mismatch", f"cycle {a.cycle} decided {action!r} at {time_s:.3f} s, the "
                                  f"approval names {a.action!r} at {a.time_s:.3f} s")
    if run != table.run:
        return refuse("stale", f"superseded: since cycle {table.run_cycle} the runtime "
                               f"recommends {table.run_action!r}")
    if run in commanded:
        return refuse("duplicate", f"this recommendation was already commanded by approval "
                                   f"{commanded[run]}")
    return Verdict(a, True)
