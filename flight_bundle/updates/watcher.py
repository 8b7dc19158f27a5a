"""The update watcher: the scan loop that takes drop-in updates from intake to the runtime.

``flight-bundle serve ... --exchange DIR`` registers :func:`make_hook`; the serve loop calls
the hook between cycles. Per call the watcher

1. polls a running script hook (:class:`flight_bundle.updates.hooks.ScriptHooks`);
2. at most every ``limits.poll_interval_s`` scans the exchange directory
   (:class:`flight_bundle.updates.intake.Intake`: complete-file detection and hostile-input
   refusal), skipping the scan of an idle, empty directory where inotify works;
3. takes at most one ready update through validation
   (:mod:`flight_bundle.updates.validation`: schema, shapes, dry run);
4. commits it, swaps it in and puts it on trial (:class:`flight_bundle.updates.swap.Swapper`),
   then moves it to ``archive/``; an ``approval`` update is judged against the runtime's
   pending decisions instead (:mod:`flight_bundle.approvals`), committed, and its accepted
   approvals commanded (no swap, no trial; taken even while another update is on trial).
   Its acknowledgement is committed with the outcome and sent after the move
   (:class:`flight_bundle.updates.store.Ack`), at once or after a restart, so the ground
   hears it once; a refusal likewise.

It also wraps :meth:`Runtime.cycle` to keep the recent telemetry the dry runs use and to judge
the cycles of a trial. Every outcome is acknowledged in the downlink
(:mod:`flight_bundle.updates.events`).
"""

from __future__ import annotations

import contextlib
import json
import os
import time
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np
from pydantic import ValidationError

from flight_bundle.approvals import judge_file
from flight_bundle.bundle import read_files
from flight_bundle.recommend import Recommendation, Recommender
from flight_bundle.runtime import Hook, Runtime
from flight_bundle.updates.dirwatch import make_notifier
from flight_bundle.updates.events import UpdateEvents, detail
from flight_bundle.updates.files import ensure_real_dir
from flight_bundle.updates.hooks import ScriptHooks
from flight_bundle.updates.intake import (
    ARCHIVE_DIR,
    REJECTED_DIR,
    RESERVED,
    STATE_DIR,
    Intake,
    Ready,
    approval_file_id,
)
from flight_bundle.updates.signature import PublicKey, bundle_id, load_public_key
from flight_bundle.updates.store import Ack, CommitError, SlotRef, StateFile, StateStore
from flight_bundle.updates.swap import Swapper, fault
from flight_bundle.updates.validation import (
    Changes,
    RecentTelemetry,
    build_changes,
    dry_run,
    parse_approvals,
)
from schemas.errors import PipelineError, UpdateError
from schemas.update import UPDATES_FILE, BundleUpdateSettings, UpdateLimits

#: Environment variable naming the state directory (default ``EXCHANGE/.state``).
STATE_ENV = "FLIGHT_BUNDLE_STATE"
#: Directory-change watches beyond ``limits.max_entries`` (the exchange root and its folders).
_SPARE_WATCHES = 8


def make_hook(runtime: Runtime, exchange: Path) -> Hook:
    """The serve loop's entry point: build the watcher, restore state, return the hook.

    Raises:
        UpdateError: the exchange or state directory cannot be used, or the state is damaged
            (whatever the cause: the serve loop then runs without updates, with an event).
    """
    state_dir = os.environ.get(STATE_ENV)
    try:
        watcher = UpdateWatcher(runtime, Path(exchange), Path(state_dir) if state_dir else None)
        watcher.restore()
    except PipelineError:
        raise
    except Exception as exc:  # a read-only or odd exchange must not stop the serve loop's start
        raise UpdateError(f"{exchange}: the update watcher cannot start "
                          f"({type(exc).__name__}: {str(exc)[:300]}); serving without "
                          "updates") from exc
    return watcher.between_cycles


class UpdateWatcher:
    """See the module docstring.

    Args:
        runtime: The runtime being served.
        exchange: The exchange directory.
        state_dir: Where slots and ``state.json`` live (default ``exchange/.state``).
        clock: Monotonic clock [s] for polling and patience (injectable for tests).
    """

    def __init__(self, runtime: Runtime, exchange: Path, state_dir: Path | None = None,
                 clock: Callable[[], float] = time.monotonic):
        self.runtime = runtime
        self.exchange = Path(exchange)
        self.clock = clock
        bundle = runtime.bundle
        files = read_files(bundle.source)
        self.mission = bundle.manifest.mission
        self.bundle_id = bundle_id(files)
        self.key = load_public_key(files)
        try:
            self.settings = (
                BundleUpdateSettings.model_validate_json(files[UPDATES_FILE])
                if UPDATES_FILE in files else BundleUpdateSettings()
            )
        except ValidationError as exc:
            raise UpdateError(f"{bundle.source}: {UPDATES_FILE}: invalid ({exc})") from exc
        limits = self.settings.limits
        self.exchange.mkdir(parents=True, exist_ok=True)
        if state_dir is None:
            state_dir = self.exchange / STATE_DIR
            ensure_real_dir(state_dir)
        self.store = StateStore(state_dir)
        self.state: StateFile = self.store.load()
        self.intake = Intake(
            exchange=self.exchange, staging=self.store.staging, staging_via=self.store.staging_via,
            limits=limits,
            mission=self.mission, bundle_id=self.bundle_id, key=self.key,
            hooks_enabled=self.settings.hooks_enabled,
            last_version=lambda kind: self.state.last_version(kind),
            outcome_of=lambda kind, version, entry: self.state.outcome(kind, version, entry),
            clock=clock,
            approval_key=self._approval_key,
            approval_outcome=lambda file_id: self.state.approval_outcome(file_id),
        )
        #: Ids of the approvals received before (mirrors ``state.approval_ids``).
        self._seen_ids = set(self.state.approval_ids)
        self._keys: tuple[object, dict[str, PublicKey]] = (None, {})
        self.events = UpdateEvents(runtime)
        self.swapper = Swapper(runtime, self.store, self.state, self.events, limits,
                               on_limits=self._set_limits)
        self.hooks = ScriptHooks(self.store, self.state, self.events, self.mission,
                                 bundle.source)
        self.recent = RecentTelemetry(limits.dry_run_records)
        self._last_scan = -float("inf")
        self._last_full_scan = -float("inf")
        self.notifier = (
            make_notifier(self.exchange, limits.max_entries + _SPARE_WATCHES, RESERVED)
            if limits.event_watch else None
        )
        self._rng = np.random.default_rng(0)  # the dry runs' sampled inputs
        self._wrap_cycle()

    @property
    def limits(self) -> UpdateLimits:
        """The update limits in force (the bundle's, or a config update's)."""
        return self.swapper.limits

    def _set_limits(self, limits: UpdateLimits) -> None:
        self.intake.limits = limits

    def _approval_key(self, key_id: str) -> PublicKey | None:
        """The public key of the operator with ``key_id`` in the approval settings in force."""
        import nacl.signing

        settings = self.runtime.parts.approvals
        if self._keys[0] is not settings:  # a config update changed the operators
            self._keys = (settings, {
                k.key_id: PublicKey(key_id=k.key_id,
                                    verify_key=nacl.signing.VerifyKey(bytes.fromhex(k.public_key)))
                for k in settings.operators.values()})
        return self._keys[1].get(key_id)

    # -- observing the cycles -------------------------------------------------------------

    def _wrap_cycle(self) -> None:
        """Wrap ``runtime.cycle`` to keep recent telemetry and judge trial cycles.

        The wrapper is transparent outside a trial. During one, an exception from the cycle
        is caught (it rolls the update back) and the cycle still yields a no-recommendation
        record, so a bad update cannot stop the loop.
        """
        inner = self.runtime.cycle

        def cycle(record: Mapping[str, object] | PipelineError) -> Recommendation:
            if isinstance(record, Mapping):
                self.recent.add_record(record)
            try:
                rec = inner(record)
            except Exception as exc:
                if not self.swapper.on_trial:
                    raise
                self._judge(error=f"{type(exc).__name__}: {exc}", decision=None, record=record)
                rec = Recommender.no_recommendation(self.runtime.stats.cycles - 1,
                                                    float(self.runtime.clock()),
                                                    [f"cycle failed: {exc}"])
                self.runtime.sink.decision(rec.decision)
                return rec
            obs = rec.decision.get("observation") or {}
            if obs:
                self.recent.add_observation(obs)
            if self.swapper.on_trial:
                self._judge(error=None, decision=rec.decision, record=record)
            return rec

        self.runtime.cycle = cycle  # type: ignore[method-assign]

    def _judge(self, **kw: object) -> None:
        """One trial cycle judged; a failure of the judging itself (the state directory full
        at a confirmation or rollback) is an event, never an exception out of the cycle."""
        try:
            self.swapper.judge(**kw)  # type: ignore[arg-type]
        except Exception as exc:  # noqa: BLE001 - the cycle must complete
            self.events.failed(exc)

    # -- the scan loop --------------------------------------------------------------------

    def between_cycles(self, runtime: Runtime | None = None) -> None:
        """Poll hooks, scan, process at most one update. Never raises."""
        try:
            self.hooks.poll()
            now = self.clock()
            if now - self._last_scan < self.limits.poll_interval_s:
                return
            self._last_scan = now
            if self._idle(now):
                return
            self._last_full_scan = now
            self.store.check()
            if self.state.pending:  # an earlier send failed (a full outbox): try again
                self._send_acks()
            busy = self.swapper.on_trial or self.hooks.running
            rejected, ready = self.intake.scan(stage=not busy)
            for problem in self.intake.displaced:
                self.events.refused(problem)
            for left in self.intake.leftovers:
                self.events.emit("update_leftover", {
                    **detail(left.entry, left.manifest, "leftover", left.reason),
                    "moved_to": left.moved_to,
                })
            self.intake.move_errors.clear()
            self.events.report(rejected, self.limits.max_events_per_scan)
            if ready is not None:
                self._process(ready)
        except Exception as exc:  # the watcher must never take the loop down
            self.events.failed(exc)

    def _idle(self, now: float) -> bool:
        """True when a scan can be skipped: inotify saw nothing, the last scan found nothing to
        wait on, and the fallback full scan is not due."""
        if self.notifier is None:
            return False
        changed = self.notifier.changed()
        return (
            not changed
            and self.intake.entries_seen == 0
            and now - self._last_full_scan < self.limits.full_scan_interval_s
        )

    def _process(self, ready: Ready) -> None:
        """Validate one ready update, then refuse it, start it (a hook) or swap it in.

        Whatever validation raises refuses the update (one bad update never blocks the next).
        The outcome and its acknowledgement are committed together (:class:`Ack`); the entry
        is moved and the event sent after that, by :meth:`_send_acks`, which a restart also
        runs: the ground hears each outcome once, with its true reason.
        """
        m = ready.manifest
        if m.kind == "approval":
            self._approve(ready)
            return
        try:
            changes = self._validate(ready)
        except Exception as exc:  # noqa: BLE001 - any failure of an update's content refuses it
            reason = str(exc) if isinstance(exc, PipelineError) else \
                f"{ready.entry}: validation failed ({type(exc).__name__}: {str(exc)[:300]})"
            try:
                with self.store.transaction(self.state):
                    self.state.note(m.kind, m.version, ready.entry, "rejected", reason)
                    self.state.pending.append(self._ack(
                        "update_rejected", ready.entry, REJECTED_DIR, reason,
                        {**detail(ready.entry, m, "rejected", reason)}))
                    self.store.commit(self.state)
            except CommitError as failed:
                self._refuse_uncommitted(ready, f"{reason}; and {failed}")
                return
            fault("reject")
            self._send_acks()
            self.store.collect(self.state)
            return
        try:
            installed = self.store.install_slot(ready.staged, m)
        except OSError as exc:
            self._refuse_uncommitted(ready, f"{self.store.slots}: cannot install the update "
                                            f"({exc.strerror or exc})")
            return
        ref = SlotRef(kind=installed.kind, version=installed.version, slot=installed.slot,
                      entry=ready.entry)
        if m.kind == "hook":
            ack = self._ack("update_accepted", ready.entry, ARCHIVE_DIR, "accepted: hook started",
                            detail(ready.entry, m, "accepted", "hook started"))
            self.state.pending.append(ack)
            try:
                self.hooks.start(ref, m, self.limits)  # commits the state, the ack with it
            except CommitError as failed:
                self._refuse_uncommitted(ready, str(failed))
                return
            self._send_acks()
            return
        previous = self.state.active.get(m.kind)
        trial = f"on trial for {self.limits.health_cycles} cycles"
        ack = self._ack("update_accepted", ready.entry, ARCHIVE_DIR, "accepted", {
            **detail(ready.entry, m, "accepted", trial),
            "previous": previous.version if previous else "bundle",
            **_authority_detail(changes),
        })
        try:
            self.swapper.commit(ref, m, changes, ack)
        except CommitError as failed:
            self._refuse_uncommitted(ready, str(failed))
            return
        self._send_acks()
        self.store.collect(self.state)

    def _approve(self, ready: Ready) -> None:
        """Judge an approval file against the runtime's pending decisions, commit, command.

        The file's id and its approvals' ids are committed with the outcome and its
        acknowledgement (so a replay is refused, also after a restart); the accepted
        approvals' actions are commanded right after the commit: at most once (a kill between
        the commit and the command events loses those commands, never repeats one).
        """
        m = ready.manifest
        settings = self.runtime.parts.approvals
        file_id = approval_file_id(m)
        try:
            approvals = parse_approvals(ready.files["approvals.json"], settings)
            signer = settings.operator_of(m.key_id)
            if signer is None:
                raise UpdateError(f"{ready.entry}: key {m.key_id} is no operator's any more (a "
                                  "config update revoked it while the file waited); refused")
        except Exception as exc:  # noqa: BLE001 - any failure of the file refuses it whole
            reason = str(exc) if isinstance(exc, PipelineError) else \
                f"{ready.entry}: approvals unreadable ({type(exc).__name__}: {str(exc)[:300]})"
            try:
                with self.store.transaction(self.state):
                    self.state.note_approvals(file_id, ready.entry, "rejected", [],
                                              settings.max_seen)
                    self.state.pending.append(self._ack(
                        "update_rejected", ready.entry, REJECTED_DIR, reason,
                        detail(ready.entry, m, "rejected", reason)))
                    self.store.commit(self.state)
            except CommitError as failed:
                self._refuse_uncommitted(ready, f"{reason}; and {failed}")
                return
            self._send_acks()
            self.store.collect(self.state)
            return
        parts = self.runtime.parts
        verdicts = judge_file(approvals, table=self.runtime.pending, seen=self._seen_ids,
                              signer=signer, now_s=self.runtime.last_time_s,
                              authority=parts.authority, settings=settings)
        approved = sum(v.accepted for v in verdicts)
        by_reason: dict[str, int] = {}
        for v in verdicts:
            if not v.accepted:
                by_reason[v.reason] = by_reason.get(v.reason, 0) + 1
        status = "accepted" if approved else "rejected"
        note = f"{approved} of {len(verdicts)} approved" + (
            "; refused: " + ", ".join(f"{k} {n}" for k, n in sorted(by_reason.items()))
            if by_reason else "")
        ack = self._ack("update_accepted" if approved else "update_rejected", ready.entry,
                        ARCHIVE_DIR if approved else REJECTED_DIR, note, {
                            **detail(ready.entry, m, status, note), "operator": signer,
                            "approved": approved, "refused": len(verdicts) - approved})
        try:
            with self.store.transaction(self.state):
                self.state.note_approvals(file_id, ready.entry, status,
                                          [a.id for a in approvals], settings.max_seen)
                self.state.pending.append(ack)
                self.store.commit(self.state)
        except CommitError as failed:
            self._refuse_uncommitted(ready, str(failed))
            return
        self._seen_ids = set(self.state.approval_ids)
        fault("approve")
        self.runtime.command_approved(verdicts)
        self._send_acks()
        self.store.collect(self.state)

    def _refuse_uncommitted(self, ready: Ready, why: str) -> None:
        """Refuse an update nothing was committed for (the state directory failed): moved to
        ``rejected/``, acknowledged, its version NOT consumed so that the ground may resend it."""
        m = ready.manifest
        self.state.pending = [a for a in self.state.pending if a.entry != ready.entry]
        self.intake.pending.discard(ready.entry)
        reason = (f"{why}; refused, nothing recorded (send it again)" if m.kind == "approval"
                  else f"{why}; refused, version {m.version} is not consumed (send it again)")
        r = self.intake.reject(ready.entry, reason, m)
        self.events.rejected(ready.entry, m, r.reason, r.moved_to)
        with contextlib.suppress(OSError, PipelineError):
            self.store.collect(self.state)

    def _ack(self, event: str, entry: str, folder: str, note: str,
             fields: Mapping[str, object]) -> Ack:
        dest = self.intake.plan(entry, folder)
        self.intake.pending.add(entry)
        return Ack(event=event, entry=entry, folder=folder, dest=dest, note=note,
                   detail=dict(fields))

    def _send_acks(self) -> None:
        """Move the entry of each committed acknowledgement, send its event, then commit it
        as sent. An entry no longer in the exchange directory was moved before a restart; an
        event the sink fails to take stays pending (tried again at the next scan).

        Raises:
            UpdateError: the sink failed to take an event.
        """
        while self.state.pending:
            ack = self.state.pending[0]
            where = self.exchange / ack.folder / ack.dest
            if os.path.lexists(where):
                moved: str | None = f"{ack.folder}/{ack.dest}"
            elif os.path.lexists(self.exchange / ack.entry):
                moved = self.intake.move(ack.entry, ack.folder, ack.dest, ack.note)
            else:
                moved = None
            fault("moved")
            fields: dict[str, object] = {**ack.detail, "moved_to": moved, "ack": ack.id}
            if moved is None and self.intake.move_errors:
                fields["move_error"] = self.intake.move_errors[-1][:200]
            errors = self.runtime.stats.sink_errors
            self.events.emit(ack.event, fields)
            if self.runtime.stats.sink_errors != errors:
                raise UpdateError(f"{ack.event} for {ack.entry[:80]}: the outbox refused it "
                                  "(full or read-only?); kept, sent again at the next scan")
            fault("sent")  # taken by the sink, not yet committed as sent
            self.state.pending.pop(0)
            self.intake.pending.discard(ack.entry)
            self.store.commit(self.state)

    def _validate(self, ready: Ready) -> Changes:
        """The changes a ready update makes, after its structural checks and dry run."""
        m = ready.manifest
        files = {f.name: ready.files[f.name] for f in m.files}
        changes = build_changes(m.kind, files, self.runtime.bundle, self.limits)
        dry_run(m.kind, changes, self.runtime.parts, self.recent, self.limits.dry_run_samples,
                self._rng)
        return changes

    # -- start-up -------------------------------------------------------------------------

    def restore(self) -> None:
        """At start-up: count a restart during a trial, then bring back the committed state."""
        if self.store.recovered_from:
            self.events.emit("update_error", {
                "status": "recovered", "reason": "state.json unreadable; used state.prev.json",
            })
        self.intake.pending = {a.entry for a in self.state.pending}
        self._send_acks()  # outcomes committed before the restart, not yet acknowledged
        trial = self.swapper.count_restart()
        self.hooks.restore()
        self.swapper.restore(trial)
        self.events.emit("update_restored", {
            "status": "restored", "versions": json.dumps(self.state.versions, sort_keys=True),
            "active": json.dumps({k: r.version for k, r in self.state.active.items()},
                                 sort_keys=True),
            "trial": self.state.trial.kind if self.state.trial else None,
            "key_id": self.key.key_id if self.key else None,
            "hooks_enabled": self.settings.hooks_enabled,
        })


def _authority_detail(changes: Changes) -> dict[str, str]:
    """For an update that sets authority: each action's level, phase number and the head of
    its evidence hash, as one JSON text (the acknowledgement an audit lines up with the
    ground's promotion record)."""
    if changes.authority is None:
        return {}
    phases = changes.phases or {}
    names = sorted(set(changes.authority.actions) | set(phases))
    body = {"default": changes.authority.default}
    for name in names:
        p = phases.get(name)
        body[name] = {"authority": changes.authority.of(name),
                      **({"phase": p.number, "evidence": (p.evidence or "")[:16]} if p else {})}
    return {"authority": json.dumps(body, sort_keys=True, separators=(",", ":"))}
