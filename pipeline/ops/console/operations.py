"""What an operator does in the console: approve, reject, promote, demote.

Each calls the same library functions as the CLI (:mod:`pipeline.ops.approvals` for the signed
approval file, :class:`pipeline.ops.ledger.Ledger` for the record, :mod:`pipeline.ops.promote`
for the authority update) and returns the steps it took, which the page shows. Nothing reaches
the uplink directory unrecorded: an approval file is written under a hidden partial name, the
review is recorded, and only then is the file renamed into place (removed if recording fails).
"""

from __future__ import annotations

import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from schemas.errors import PipelineError, UpdateError


@dataclass
class Outcome:
    """What an operation did, step by step, for the page.

    Attributes:
        ok: Whether it completed.
        title: One line (``approved decision 12 (charge)``).
        steps: What was done, in order.
        error: Why it stopped (empty when ``ok``).
    """

    ok: bool
    title: str
    steps: list[str] = field(default_factory=list)
    error: str = ""

    def as_dict(self) -> dict[str, Any]:
        return {"ok": self.ok, "title": self.title, "steps": self.steps, "error": self.error}


def _key_of(keys_dir: Path, operator: str) -> Path:
    path = Path(keys_dir) / f"{operator}.secret"
    if not path.is_file():
        raise UpdateError(f"approval: no signing key for operator {operator!r} at {path}; hint: "
                          f"pipeline keygen --operator {operator} (and list its public key in "
                          "the bundle's approval settings)")
    return path


def approve(settings: Any, ledger: Any, decision_ids: list[int], operator: str) -> Outcome:
    """Approve pending recommendations: one signed approval file for all of them, then the
    reviews in the ledger (``decision_ids`` a pass's worth, or one)."""
    from pipeline.ops.approvals import approval_for, make_approvals

    ids = sorted(set(int(i) for i in decision_ids))
    what = ", ".join(str(i) for i in ids)
    out = Outcome(False, f"approve decision{'s' if len(ids) > 1 else ''} {what}")
    if not ids:
        out.error = "no decision selected"
        return out
    try:
        decisions = [ledger.decision(i) for i in ids]
        for d in decisions:
            if d.get("review"):
                raise UpdateError(f"decision {d['id']} was already {d['review']['verdict']}")
            if d.get("authority") != "recommend":
                raise UpdateError(f"decision {d['id']}: {d.get('action')!r} is "
                                  f"{d.get('authority') or 'no recommendation'}; nothing to approve")
        out.steps.append("checked: " + "; ".join(
            f"decision {d['id']} (cycle {d['cycle']}, {d['action']}) is pending" for d in decisions))
        approvals = [approval_for(d, operator, settings.approval_expiry_s) for d in decisions]
        key = _key_of(settings.operator_keys, operator)
        uplink = Path(settings.uplink_dir)
        uplink.mkdir(parents=True, exist_ok=True)
        name = f"approval-{operator}-{time.time_ns()}"
        partial, final = uplink / f".partial-{name}", uplink / name
        make_approvals(Path(settings.bundle), approvals, key, partial)
        out.steps.append(f"signed {len(approvals)} approval(s) with {operator}'s key "
                         f"(expires {settings.approval_expiry_s:g} s after each decision)")
        try:  # all or none, one transaction
            ledger.record_reviews([(d["id"], "approve", "", str(final)) for d in decisions],
                                  operator)
        except Exception:
            shutil.rmtree(partial, ignore_errors=True)
            raise
        partial.rename(final)
        out.steps.append(f"recorded in the ledger: approved by {operator}")
        out.steps.append(f"approval file ready to uplink: {final}")
        out.ok = True
    except PipelineError as exc:
        out.error = str(exc)
    return out


def reject(ledger: Any, decision_id: int, operator: str, reason: str) -> Outcome:
    """Reject one pending recommendation with the operator's reason."""
    out = Outcome(False, f"reject decision {decision_id}")
    try:
        ledger.record_review(int(decision_id), "reject", operator, reason=reason)
        out.steps.append(f"recorded in the ledger: rejected by {operator}: {reason.strip()}")
        out.ok = True
    except PipelineError as exc:
        out.error = str(exc)
    return out


def _phase_change(verb: str, settings: Any, ledger: Any, src: Any, action: str, operator: str,
                  reason: str) -> Outcome:
    from pipeline.ops import promote as phase

    target = "autonomous" if verb == "promote" else "recommend"
    out = Outcome(False, f"{verb} {action} to {target}")
    try:
        if settings.update_key is None:
            raise UpdateError(f"{verb}: the console has no update key (the mission's key signs "
                              "authority updates); hint: restart it with --key")
        if src.trust is None:
            raise UpdateError(f"{verb}: the mission file has no trust: section")
        kwargs = dict(bundle=Path(settings.bundle), key=Path(settings.update_key),
                      uplink=Path(settings.uplink_dir), operator=operator)
        if verb == "promote":
            change = phase.promote(ledger, src.trust, action, **kwargs)
            out.steps.append("checked: every criterion holds")
        else:
            change = phase.demote(ledger, src.trust, action, reason=reason, **kwargs)
        out.steps.append(f"signed authority update v{change.update_version} "
                         f"({action}: {change.phase}, evidence {change.evidence_hash[:16]})")
        out.steps.append(f"recorded in the ledger: {verb} #{change.promotion_id} by {operator}")
        out.steps.append(f"update ready to uplink: {change.update_dir}")
        out.ok = True
    except PipelineError as exc:
        out.error = str(exc)
    return out


def promote(settings: Any, ledger: Any, src: Any, action: str, operator: str,
            reason: str = "") -> Outcome:
    """Promote an action to autonomous, as ``pipeline ops promote`` does (refused unless every
    criterion holds; the refusal lists what is missing)."""
    return _phase_change("promote", settings, ledger, src, action, operator, reason)


def demote(settings: Any, ledger: Any, src: Any, action: str, operator: str,
           reason: str = "") -> Outcome:
    """Return an action to recommend, as ``pipeline ops demote`` does (no criteria)."""
    return _phase_change("demote", settings, ledger, src, action, operator, reason)
