"""Promotion and demotion: the signed authority update and its record in the ledger.

:func:`promote` refuses unless every criterion of the action holds
(:meth:`pipeline.ops.ledger.Ledger.per_action_status`); :func:`demote` needs none. Both build
the whole authority the bundle should fly with (the bundle's own ``authority.json`` with every
action's ledger phase applied) with each action's phase and evidence hash
(:class:`schemas.update.ActionPhase`), write it as a ``config`` drop-in signed with the
mission's update key (:func:`pipeline.signing.make_config_update`, the machinery of ``pipeline
update make config``) into the uplink directory, and record the change with its evidence and hash.

Audit: a promotion row holds the evidence it was decided on (``evidence``: the action's phase,
the ledger's latest mission time, the phase start, the gate, and every reviewed decision as
``[decision id, layout id, time_s, cycle, verdict]``) and the criteria; ``evidence_hash`` is
the sha256 of that canonical JSON (:func:`pipeline.ops.criteria.evidence_hash`).
:func:`replay` re-reads those decisions' verdicts from the ledger, hashes them again and
re-evaluates the criteria: a promotion is sound when both agree with the record.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from pipeline.ops.criteria import Evidence, Review, Status, evaluate, evidence_hash
from pipeline.ops.db import LedgerError, utc_now
from pipeline.ops.ledger import Ledger
from schemas.trust import ActionTrust, Trust


@dataclass(frozen=True)
class Change:
    """A promotion or demotion made: the record id, the update written, the status behind it."""

    promotion_id: int
    action: str
    phase: str
    update_dir: Path
    update_version: int
    evidence_hash: str
    status: Status


def _bundle_facts(bundle: Path):
    from flight_bundle.bundle import load_bundle

    b = load_bundle(bundle)
    return b, b.authority, bool(b.manifest.validation.passed)


def status(ledger: Ledger, trust: Trust, bundle: Path | None = None,
           actions: list[str] | None = None) -> list[Status]:
    """Per action: phase, criteria against the evidence, demotion flags.

    With ``bundle`` the actions, their starting authority and the validation gate come from
    the flying bundle; without it ``actions`` must be given and the gate is unknown.
    """
    if bundle is not None:
        b, authority, gate = _bundle_facts(bundle)
        names = list(b.action_spec.names)
    else:
        authority, gate, names = None, None, list(actions or trust.actions)
    return ledger.per_action_status(trust, names, authority, gate)


def promote(ledger: Ledger, trust: Trust, action: str, *, bundle: Path, key: Path,
            uplink: Path, operator: str, version: int | None = None) -> Change:
    """Promote ``action`` to ``autonomous`` if every criterion holds.

    Raises:
        LedgerError: unknown action, already autonomous, or a criterion does not hold (the
            message lists what is missing).
        UpdateError: the update cannot be built or signed (wrong key, unreadable bundle).
    """
    found = _one(ledger, trust, bundle, action)
    if found.phase == "autonomous":
        raise LedgerError(f"promote {action}: it is autonomous already")
    if not found.eligible:
        raise LedgerError(f"promote {action}: refused, criteria not met: " + "; ".join(found.missing))
    return _change(ledger, trust, action, "autonomous", found, bundle=bundle, key=key,
                   uplink=uplink, operator=operator, version=version,
                   reason="every criterion holds")


def demote(ledger: Ledger, trust: Trust, action: str, *, bundle: Path, key: Path, uplink: Path,
           operator: str, reason: str = "", version: int | None = None) -> Change:
    """Return ``action`` to ``recommend`` (no criteria needed).

    Raises:
        LedgerError: unknown action, or it is in ``recommend`` already.
    """
    found = _one(ledger, trust, bundle, action)
    if found.phase == "recommend":
        raise LedgerError(f"demote {action}: it is in recommend already")
    why = reason or ("; ".join(found.demote_flags) if found.demote_flags else "operator decision")
    return _change(ledger, trust, action, "recommend", found, bundle=bundle, key=key,
                   uplink=uplink, operator=operator, version=version, reason=why)


def _one(ledger: Ledger, trust: Trust, bundle: Path, action: str) -> Status:
    rows = {s.action: s for s in status(ledger, trust, bundle)}
    if action not in rows:
        import difflib

        near = difflib.get_close_matches(action, rows, n=1)
        hint = f"; did you mean {near[0]!r}?" if near else ""
        raise LedgerError(f"ACTION: no action {action!r} in the bundle (have {sorted(rows)}){hint}")
    return rows[action]


def phases_for(ledger: Ledger, bundle: Path, action: str, phase: str, evidence: str,
               note: str) -> tuple[str, dict[str, Any]]:
    """The bundle's default authority and every action's :class:`ActionPhase` after the change:
    the bundle's own authority, the ledger's promotions and demotions, then ``action``."""
    from schemas.update import ActionPhase

    b, authority, _ = _bundle_facts(bundle)
    phases = {a: ActionPhase(phase=authority.of(a)) for a in b.action_spec.names}
    for row in ledger.promotions():
        if row["action"] in phases:
            phases[row["action"]] = ActionPhase(phase=row["phase"], evidence=row["evidence_hash"],
                                                decided_utc=row["decided_utc"],
                                                note=f"by {row['operator']}"[:200])
    phases[action] = ActionPhase(phase=phase, evidence=evidence, decided_utc=utc_now(),
                                 note=note[:200])
    return authority.default, phases


def _change(ledger: Ledger, trust: Trust, action: str, phase: str, found: Status, *,
            bundle: Path, key: Path, uplink: Path, operator: str, version: int | None,
            reason: str) -> Change:
    from pipeline.signing import authority_update, make_config_update

    evidence = ledger.evidence(action, found.phase, _bundle_facts(bundle)[2])
    digest = evidence_hash(evidence, trust.actions.get(action))
    default, phases = phases_for(ledger, bundle, action, phase, digest,
                                 f"{phase} by {operator}: {reason}")
    config = authority_update(phases, default=default)
    version = int(time.time()) if version is None else version
    latest = max((p["update_version"] or 0 for p in ledger.promotions()), default=0)
    version = max(version, latest + 1)  # config versions must grow from one update to the next
    out = Path(uplink) / f"authority-{action}-{phase}-{version}"
    make_config_update(config, bundle=bundle, key=key, out_dir=out, version=version,
                       description=f"{action} -> {phase} by {operator}; evidence {digest[:16]}")
    record = {"evidence": evidence.canonical(),
              "criteria": (trust.actions[action].model_dump(mode="json")
                           if action in trust.actions else None),
              "status": found.to_json(),
              "update": config.model_dump(mode="json")}
    pid = ledger.record_promotion(action, phase, operator, digest, record, reason,
                                  update_dir=str(out), update_version=version)
    return Change(pid, action, phase, out, version, digest, found)


def replay(ledger: Ledger, promotion_id: int) -> dict[str, Any]:
    """Re-derive a recorded promotion from the ledger: the hash and the verdict again.

    Returns ``{"hash_matches", "eligible_again", "recorded_hash", "replayed_hash"}``.

    Raises:
        LedgerError: no such promotion.
    """
    rows = [p for p in ledger.promotions() if p["id"] == promotion_id]
    if not rows:
        raise LedgerError(f"audit: no promotion {promotion_id}")
    row = rows[0]
    record = json.loads(row["evidence"])
    ev = record["evidence"]
    ids = [r[0] for r in ev["reviews"]]
    verdicts = ledger.verdicts(ids)
    reviews = tuple(Review(i, lid, t, c, verdicts.get(i, "missing"))
                    for i, lid, t, c, _ in ev["reviews"])
    again = Evidence(ev["action"], ev["phase"], ev["latest_s"], ev["phase_start_s"], reviews,
                     (), ev["gate_passed"])
    criteria = ActionTrust.model_validate(record["criteria"]) if record["criteria"] else None
    replayed = evidence_hash(again, criteria)
    from schemas.trust import DemoteWhen

    verdict = evaluate(again, criteria, DemoteWhen())
    return {"hash_matches": replayed == row["evidence_hash"], "eligible_again": verdict.eligible,
            "recorded_hash": row["evidence_hash"], "replayed_hash": replayed}
