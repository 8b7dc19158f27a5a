"""A scripted operator for phase-5 emulation: reviews a pass's recommendations by a rule.

The rule approves the agent's recommendation except in a declared share of its
recommendations per action (``disagree``: action -> share), chosen by a seeded hash of the
decision's cycle, so the same decision gets the same verdict whether it is seen live at a
pass or later in the ledger. A rejected recommendation is answered with the operator's own
choice, the agent's runner-up action by probability.

The verdicts go through the same library calls the console makes
(:meth:`pipeline.ops.ledger.Ledger.record_reviews`, :func:`pipeline.ops.approvals.make_approvals`).
"""

from __future__ import annotations

import hashlib
import os
import struct
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pipeline.ops.db import LedgerError
from pipeline.ops.ledger import Ledger


@dataclass(frozen=True)
class Verdict:
    """The operator's answer to one recommendation, and what the bus is told to do."""

    approve: bool
    reason: str
    command: str  # the action the operator commands: the agent's, or the operator's own


@dataclass(frozen=True)
class ScriptedOperator:
    """Approves unless its rule disagrees.

    Attributes:
        name: The operator's name (the approval key is ``keys/operators/<name>.secret``).
        disagree: Action -> [1] share of that action's recommendations the operator rejects.
        seed: Seeds which recommendations those are.
    """

    name: str = "scripted"
    disagree: Mapping[str, float] = field(default_factory=dict)
    seed: int = 0

    def __post_init__(self) -> None:
        for action, share in self.disagree.items():
            if not 0.0 <= share <= 1.0:
                raise LedgerError(f"scripted operator: disagree.{action}: expected a share in "
                                  f"[0, 1], got {share}")

    def _draw(self, cycle: int) -> float:
        digest = hashlib.sha256(struct.pack("<qq", self.seed, int(cycle))).digest()
        return int.from_bytes(digest[:8], "little") / 2.0**64

    def verdict(self, cycle: int, action: str, probs: Mapping[str, float | None]) -> Verdict:
        share = self.disagree.get(action, 0.0)
        if self._draw(cycle) >= share:
            return Verdict(True, "", action)
        others = sorted(((p or 0.0, a) for a, p in probs.items() if a != action), reverse=True)
        instead = others[0][1] if others else action
        return Verdict(False, f"scripted rule: rejects {share:.0%} of {action}; commands "
                              f"{instead} instead", instead)

    def review_pass(self, ledger: Ledger, approval_files: Mapping[int, str] | None = None,
                    ) -> dict[str, int]:
        """Review every pending recommendation in the ledger (one transaction).

        Args:
            ledger: The ledger.
            approval_files: Cycle -> the signed approval file sent for it at a pass.

        Returns:
            ``{"approved": n, "rejected": m}``.
        """
        files = approval_files or {}
        rows = ledger.pending(limit=1_000_000)
        reviews, counts = [], {"approved": 0, "rejected": 0}
        for r in reversed(rows):  # oldest first
            v = self.verdict(r["cycle"], r["action"], r["probs"])
            reviews.append((r["id"], "approve" if v.approve else "reject", v.reason,
                            files.get(r["cycle"]) if v.approve else None))
            counts["approved" if v.approve else "rejected"] += 1
        ledger.record_reviews(reviews, self.name)
        return counts


def send_approval(bundle: Path, decision: Mapping[str, Any], operator: str, key: Path,
                  uplink: Path, exchange: Path, expires_in_s: float) -> Path:
    """Sign one approval (H-approve's ``approval`` kind) and move it into the exchange dir.

    Written in the uplink directory first, then renamed into the exchange directory, so the
    watcher never sees a half-written update.
    """
    from pipeline.ops.approvals import approval_for, make_approvals

    approval = approval_for(decision, operator, expires_in_s)
    staged = Path(uplink) / f"approval-{decision['cycle']}-{approval.id[:8]}"
    make_approvals(bundle, [approval], key, staged)
    target = Path(exchange) / staged.name
    os.rename(staged, target)
    return target
