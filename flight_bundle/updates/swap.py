"""Commit, swap, health trial and rollback of a validated update, and the restore at start-up.

A swap commits first (:mod:`flight_bundle.updates.store`: the slot, then one ``os.replace`` of
``state.json``), then swaps the parts in through :meth:`Runtime.swap`, keeping the previous
version as last-known-good. The next ``limits.health_cycles`` cycles are a trial (no
exception, finite probabilities, and for a new translator no record refused that the previous
one accepts); a failure rolls back at once, success confirms the update. A restart while on
trial counts against ``limits.max_trial_restarts``; one more rolls back before the first cycle.
"""

from __future__ import annotations

import os
import signal
from collections.abc import Callable, Mapping

import numpy as np

from flight_bundle.runtime import Runtime, bundle_update_settings
from flight_bundle.translator import Translator
from flight_bundle.updates.events import REASON_CHARS, UpdateEvents
from flight_bundle.updates.store import Ack, SlotRef, StateFile, StateStore, Trial
from flight_bundle.updates.validation import Changes, build_changes
from schemas.errors import PipelineError
from schemas.update import UpdateLimits, UpdateManifest

#: The kinds that replace runtime parts (a hook runs once and replaces nothing).
SWAPPED_KINDS = ("policy", "translator", "config")
#: Fault injection for the crash tests: ``slot``, ``commit`` (of a swap), ``reject`` (the
#: commit of a refusal), ``approve`` (the commit of an approval file, its commands not yet
#: sent) or ``moved`` (an acknowledged entry moved, its event not yet sent) kills the
#: process (SIGKILL) right after that step. Unset in flight.
FAULT_ENV = "FLIGHT_BUNDLE_UPDATE_FAULT"


def fault(point: str) -> None:
    if os.environ.get(FAULT_ENV) == point:
        os.kill(os.getpid(), signal.SIGKILL)


class Swapper:
    """Puts validated updates into the runtime and takes them out again.

    Args:
        runtime: The runtime being served.
        store: The state directory.
        state: The committed state (shared with the watcher, changed in place).
        events: Where acknowledgements go.
        bundle_limits: The bundle's own update limits (what a config rollback restores).
        on_limits: Called with the new limits whenever a swap changes them.
    """

    def __init__(self, runtime: Runtime, store: StateStore, state: StateFile,
                 events: UpdateEvents, bundle_limits: UpdateLimits,
                 on_limits: Callable[[UpdateLimits], None]):
        self.runtime = runtime
        self.store = store
        self.state = state
        self.events = events
        self.bundle_limits = bundle_limits
        #: The update limits in force (a config update may change them).
        self.limits = bundle_limits
        self.on_limits = on_limits

    @property
    def on_trial(self) -> bool:
        return self.state.trial is not None

    # -- commit and swap ----------------------------------------------------------------

    def commit(self, ref: SlotRef, manifest: UpdateManifest, changes: Changes,
               ack: Ack | None = None) -> None:
        """Commit an installed slot as active and on trial, then swap it in.

        Args:
            ref: The installed slot.
            manifest: Its manifest.
            changes: What it swaps in.
            ack: Its acknowledgement, committed with it (sent by the caller after the swap,
                or after a restart if the process dies first).

        Raises:
            CommitError: the state could not be committed; nothing changed.
        """
        kind = manifest.kind
        fault("slot")
        with self.store.transaction(self.state):
            previous = self.state.active.get(kind)
            self.state.lkg[kind] = previous
            self.state.active[kind] = ref
            self.state.trial = Trial(kind=kind, version=manifest.version)
            self.state.note(kind, manifest.version, ref.entry, "accepted")
            if ack is not None:
                self.state.pending.append(ack)
            self.store.commit(self.state)  # the commit point: a restart runs the new version
        fault("commit")
        self.apply(changes, f"update {kind} v{manifest.version} ({ref.entry})")

    def apply(self, changes: Changes, reason: str) -> None:
        """Swap the runtime parts ``changes`` sets, then its limits."""
        parts = changes.runtime_parts()
        if parts:
            self.runtime.swap(reason, version=self.version_label(), **parts)
        if changes.limits is not None:
            self.limits = changes.limits
            self.on_limits(changes.limits)

    def version_label(self) -> str:
        """The bundle version, then ``KIND-VERSION`` of every active update."""
        base = self.runtime.bundle.manifest.bundle_version
        tags = [f"{k}-{r.version}" for k, r in sorted(self.state.active.items())
                if k in SWAPPED_KINDS]
        return "+".join([base, *tags])

    def changes_for(self, kind: str, ref: SlotRef | None) -> Changes:
        """Swap changes for a slot, or for the bundle's own files when ``ref`` is None.

        Raises:
            UpdateError: the slot is damaged or no longer fits the bundle.
        """
        bundle = self.runtime.bundle
        if ref is None:
            if kind == "policy":
                return Changes(policy=bundle.policy)
            if kind == "translator":
                return Changes(translator=Translator(bundle.translator, bundle.observation_spec))
            return Changes(authority=bundle.authority, downlink=bundle.downlink,
                           limits=self.bundle_limits,
                           approvals=bundle_update_settings(bundle).approvals)
        _manifest, files = self.store.read_slot(ref)
        changes = build_changes(kind, files, bundle, self.limits)
        if kind == "config":  # a config update replaces only what it names
            changes = changes.over(self.changes_for("config", None))
        return changes

    # -- the health trial -----------------------------------------------------------------

    def judge(self, error: str | None, decision: Mapping[str, object] | None,
              record: object) -> None:
        """Count one trial cycle as healthy, or roll back; confirm after enough of them.

        Args:
            error: What the cycle raised, if it did.
            decision: The cycle's decision record (None when it raised).
            record: The telemetry record the cycle was given.
        """
        trial = self.state.trial
        if trial is None:
            return
        problem = error
        if problem is None and decision is not None:
            probs = list((decision.get("probs") or {}).values())
            if probs and not all(np.isfinite(probs)):
                problem = f"non-finite action probabilities {probs}"
            elif decision.get("action") is None and trial.kind == "translator":
                problem = self._shadow_translate(record, decision)
        if problem is not None:
            self.rollback(f"health check failed after {trial.healthy_cycles} healthy cycles: "
                          f"{problem}")
            return
        trial.healthy_cycles += 1
        if trial.healthy_cycles >= self.limits.health_cycles:
            entry = self.state.active[trial.kind].entry if trial.kind in self.state.active else ""
            self.state.trial = None
            self.state.note(trial.kind, trial.version, entry, "confirmed")
            self.store.commit(self.state)
            self.events.emit("update_confirmed", {
                "update": entry, "kind": trial.kind, "version": trial.version,
                "status": "confirmed", "reason": f"{self.limits.health_cycles} healthy cycles",
            })

    def _shadow_translate(self, record: object, decision: Mapping[str, object]) -> str | None:
        """A refusal by a new translator counts if the last-known-good one accepts the record."""
        if not isinstance(record, Mapping):
            return None
        try:
            old = self.changes_for("translator", self.state.lkg.get("translator")).translator
            old.translate(record)
        except (PipelineError, KeyError):
            return None
        return f"the new translator refuses a record the previous one accepts: " \
               f"{'; '.join(decision.get('problems') or [])[:300]}"

    # -- rollback and restore -------------------------------------------------------------

    def rollback(self, reason: str) -> None:
        """Return the kind on trial to its last-known-good and downlink why."""
        trial = self.state.trial
        if trial is None:
            return
        kind = trial.kind
        bad = self.state.active.get(kind)
        good = self.state.lkg.get(kind)
        if good is None:
            self.state.active.pop(kind, None)
        else:
            self.state.active[kind] = good
        self.state.trial = None
        self.state.note(kind, trial.version, bad.entry if bad else "", "rolled_back", reason)
        self.store.commit(self.state)
        self.apply(self.changes_for(kind, good),
                   f"rollback {kind} v{trial.version}: {reason[:200]}")
        self.store.collect(self.state)
        self.events.emit("update_rolled_back", {
            "update": bad.entry if bad else "", "kind": kind, "version": trial.version,
            "status": "rolled_back", "reason": reason[:REASON_CHARS],
            "restored": good.version if good else "bundle",
        })

    def count_restart(self) -> Trial | None:
        """At start-up: a trial interrupted by the restart counts one restart more."""
        trial = self.state.trial
        if trial is not None:
            trial.restarts += 1
            self.store.commit(self.state)
        return trial

    def restore(self, trial: Trial | None) -> None:
        """At start-up: swap the committed versions back in; roll back a crash-looping trial.

        A slot that can no longer be used falls back to its last-known-good (acknowledged).

        Args:
            trial: The trial as :meth:`count_restart` left it.
        """
        changes = Changes()
        restored = {}
        for kind in SWAPPED_KINDS:
            ref = self.state.active.get(kind)
            if ref is None:
                continue
            if trial is not None and trial.kind == kind and \
                    trial.restarts > self.limits.max_trial_restarts:
                continue  # rolled back below
            try:
                changes = self.changes_for(kind, ref).over(changes)
                restored[kind] = ref.version
            except PipelineError as exc:
                fallback = self.state.lkg.get(kind)
                if fallback is None:
                    self.state.active.pop(kind, None)
                else:
                    self.state.active[kind] = fallback
                if trial is not None and trial.kind == kind:
                    self.state.trial = None
                self.store.commit(self.state)
                self.events.emit("update_rolled_back", {
                    "update": ref.entry, "kind": kind, "version": ref.version,
                    "status": "rolled_back", "reason": f"slot unusable at start-up: {exc}",
                    "restored": fallback.version if fallback else "bundle",
                })
                if fallback is not None:
                    changes = self.changes_for(kind, fallback).over(changes)
        if not changes.empty:
            self.apply(changes, f"restore {restored}")
        self.store.collect(self.state)
        if trial is not None and self.state.trial is not None and \
                trial.restarts > self.limits.max_trial_restarts:
            self.rollback(f"restarted {trial.restarts} time(s) while on trial (more than "
                          f"{self.limits.max_trial_restarts} allowed)")
