"""The pages' contents: plain dicts built from the ledger, the bundle and the validate report.

No HTTP here: :mod:`pipeline.ops.console.app` renders these with Jinja2 and the JSON API returns
them as they are, so a page and the API never disagree.
"""

from __future__ import annotations

import json
import threading
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.explain.attribution import explain
from pipeline.explain.groups import readings
from pipeline.explain.sanity import nearest_case

#: Recommendations the pending page lists at most (newest first).
PENDING_LIMIT = 50
#: Timeline items the bundle page lists.
TIMELINE_LIMIT = 60
#: Explanations kept in memory (the pages show the newest recommendations).
EXPLAINED_CACHE = 2000


class StatusCache:
    """The per-action status (criteria against the ledger), computed in a background thread.

    The page weighs the criteria on the ledger's counts (``rows=False``: the same verdicts as
    ``pipeline ops status``, without reading and hashing every reviewed decision, which
    promote does); still, it is computed once per ledger state, off the request: every write (ingest, review,
    promotion) adds rows, so the row counts and the latest decision time name the state. A
    page asked for while the ledger has changed gets the last status, marked stale, and the
    new one is computed meanwhile; only the very first request waits.
    """

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._key: Any = None
        self._value: list[Any] | None = None
        self._running: Any = None
        self._done = threading.Event()
        self.error: str = ""

    def get(self, key: Any, compute: Callable[[], list[Any]], first_wait_s: float = 60.0,
            stale_wait_s: float = 0.25) -> tuple[list[Any], bool]:
        """``(status, stale)`` for ledger state ``key``: waits up to ``first_wait_s`` when
        there is no status yet, ``stale_wait_s`` for a new one when there is."""
        with self._lock:
            if self._key == key and self._value is not None:
                return self._value, False
            if self._running != key:
                self._running = key
                self._done.clear()
                threading.Thread(target=self._run, args=(key, compute), daemon=True).start()
            first = self._value is None
        self._done.wait(first_wait_s if first else stale_wait_s)
        with self._lock:
            if self._value is None:
                return [], True
            return self._value, self._key != key

    def _run(self, key: Any, compute: Callable[[], list[Any]]) -> None:
        try:
            value, error = compute(), ""
        except Exception as exc:  # shown in the page; the previous status stays
            value, error = None, f"{type(exc).__name__}: {exc}"
        with self._lock:
            if value is not None:
                self._key, self._value = key, value
            self.error = error
            if self._running == key:
                self._running = None
            self._done.set()


@dataclass
class Sources:
    """What the views read besides the ledger, loaded once when the app starts.

    Attributes:
        bundle: The flying bundle (:class:`flight_bundle.bundle.Bundle`).
        wheel_names: Reaction wheel names (the mission's), for operator labels.
        report: The validate report (``report.json``), or None.
        validate_dir: Where its PNGs are, or None.
        approval_expiry_s: [s] Approval lifetime after its decision (mission time).
        trust: The mission's ``trust:`` section (None: the mission declares none).
    """

    bundle: Any
    wheel_names: tuple[str, ...] = ()
    report: dict[str, Any] | None = None
    validate_dir: Path | None = None
    approval_expiry_s: float = 3600.0
    trust: Any = None
    explained: OrderedDict[int, dict[str, Any]] = field(default_factory=OrderedDict)
    status: StatusCache = field(default_factory=lambda: StatusCache())

    @classmethod
    def load(cls, bundle_path: Path, mission: Any, validate_dir: Path | None,
             approval_expiry_s: float) -> Sources:
        from flight_bundle.bundle import load_bundle

        report = None
        if validate_dir is not None and (Path(validate_dir) / "report.json").is_file():
            report = json.loads((Path(validate_dir) / "report.json").read_text(encoding="utf-8"))
        return cls(
            bundle=load_bundle(bundle_path),
            wheel_names=tuple(w.name for w in mission.reaction_wheels),
            report=report,
            validate_dir=Path(validate_dir) if validate_dir is not None else None,
            approval_expiry_s=approval_expiry_s,
            trust=getattr(mission, "trust", None),
        )

    def plots(self) -> list[str]:
        """The validate stage's PNG file names."""
        if self.validate_dir is None or not self.validate_dir.is_dir():
            return []
        return sorted(p.name for p in self.validate_dir.glob("*.png"))


def _vector(spec: Any, observation: dict[str, float]) -> np.ndarray | None:
    """The observation dict of a decision as the policy's vector (None if incomplete)."""
    try:
        return np.array([float(observation[n]) for n in spec.names])
    except (KeyError, TypeError, ValueError):
        return None


def explanation(src: Sources, decision: dict[str, Any]) -> dict[str, Any]:
    """Which operator features moved a recommendation, and the nearest sanity case.

    Cached per decision id (a decision never changes once ingested), the most recent
    :data:`EXPLAINED_CACHE` of them.
    """
    key = decision.get("id")
    if key is not None and key in src.explained:
        src.explained.move_to_end(key)
        return src.explained[key]
    b = src.bundle
    x = _vector(b.observation_spec, decision.get("observation") or {})
    out: dict[str, Any] = {"available": False, "groups": [], "nearest": None}
    if x is None or decision.get("action") not in b.action_spec.names:
        out["why_not"] = "the downlink did not bring this decision's full observation"
    else:
        exp = explain(b.policy.probs, b.observation_spec, b.action_spec.names, x,
                      action=decision["action"], wheel_names=src.wheel_names)
        total = sum(abs(g.value) for g in exp.groups) or 1.0
        out.update(
            available=True,
            probability=exp.probability,
            baseline_probability=exp.baseline_probability,
            completeness_gap=exp.completeness_gap,
            groups=[{**asdict(g), "share": abs(g.value) / total} for g in exp.groups],
            readings=readings(b.observation_spec, x, src.wheel_names),
        )
        cases = (src.report or {}).get("sanity_cases", [])
        near = nearest_case(cases, b.observation_spec, x, decision.get("probs"), src.wheel_names)
        out["nearest"] = asdict(near) if near is not None else None
    if key is not None:
        src.explained[key] = out
        while len(src.explained) > EXPLAINED_CACHE:
            src.explained.popitem(last=False)
    return out


def _superseding(ledger: Any, items: list[dict[str, Any]]) -> dict[int, dict[str, Any]]:
    """Per pending decision id, the later decision that superseded it by the runtime's rule
    (a newer decision recommended another action), if any."""
    if not items:
        return {}
    since = min(d["time_s"] for d in items)
    later = sorted((t for t in ledger.timeline(limit=10_000, since_s=since)
                    if t["kind"] == "decision" and t.get("action")),
                   key=lambda t: (t["time_s"], t["cycle"]))
    out: dict[int, dict[str, Any]] = {}
    for d in items:
        for t in later:
            if (t["time_s"], t["cycle"]) > (d["time_s"], d["cycle"]) and t["action"] != d["action"]:
                out[d["id"]] = t
                break
    return out


def pending(src: Sources, ledger: Any, limit: int = PENDING_LIMIT,
            action: str | None = None) -> dict[str, Any]:
    """The pending recommendations, newest first, each with its explanation, the time left
    before its approval would expire, and whether a later decision superseded it."""
    now = ledger.latest_time_s()
    rows = ledger.pending(limit=limit, action=action)
    superseded = _superseding(ledger, rows)
    items = []
    for d in rows:
        left = d["time_s"] + src.approval_expiry_s - (now if now is not None else d["time_s"])
        probs = sorted((d.get("probs") or {}).items(), key=lambda kv: -kv[1])
        items.append({
            **d,
            "superseded_by": superseded.get(d["id"]),
            "probs_sorted": probs,
            "instructions": list(src.bundle.instructions.get(d["action"], ())),
            "time_left_s": left,
            "expired": left <= 0,
            "explanation": explanation(src, d),
        })
    return {"now_s": now, "items": items, "expiry_s": src.approval_expiry_s, "action": action,
            "actions": list(src.bundle.action_spec.names)}


def actions(src: Sources, ledger: Any) -> dict[str, Any]:
    """Per action: phase, each criterion against the ledger, what is missing, history."""
    names = src.bundle.action_spec.names
    gate = (src.bundle.manifest.validation.passed if src.bundle.manifest.validation else None)
    rows = []
    statuses, stale = ([], False) if src.trust is None else _statuses(src, ledger, names, gate)
    by_name = {s.action: s for s in statuses}
    phases = ledger.phases(names, src.bundle.authority)
    for name in names:
        s = by_name.get(name)
        rows.append({
            "action": name,
            "phase": phases[name],  # always the ledger's current phase (cheap), never stale
            "eligible": bool(s is not None and s.eligible),
            "criteria": [asdict(c) for c in s.criteria] if s is not None else [],
            "missing": s.missing if s is not None else ["the mission file has no trust: section"],
            "demote_flags": list(s.demote_flags) if s is not None else [],
            "counts": dict(s.counts) if s is not None else {},
            "evidence_hash": s.evidence_hash if s is not None else "",
            "history": ledger.promotions(name),
        })
    return {"actions": rows, "stale": stale, "error": src.status.error}


def _statuses(src: Sources, ledger: Any, names: Any, gate: bool | None,
              ) -> tuple[list[Any], bool]:
    """The per-action status for the ledger's current state (see :class:`StatusCache`)."""
    key = (tuple(sorted(ledger.counts().items())), ledger.latest_time_s())
    return src.status.get(key, lambda: ledger.per_action_status(
        src.trust, names, src.bundle.authority, gate, rows=False))


def bundle(src: Sources, ledger: Any, limit: int = TIMELINE_LIMIT) -> dict[str, Any]:
    """The bundle in flight: manifest, the validation gate and its plots, the recent downlink."""
    m = src.bundle.manifest
    report = src.report or {}
    return {
        "manifest": m.model_dump(mode="json"),
        "gate": report.get("gate") or {"passed": m.validation.passed,
                                        "reasons": list(m.validation.reasons), "checks": {}},
        "plots": src.plots(),
        "attribution": report.get("attribution") or [],
        "timeline": ledger.timeline(limit=limit),
        "counts": ledger.counts(),
    }
