"""The update watcher: validate, swap, health-check, roll back, acknowledge.

``flight-bundle serve ... --exchange DIR`` registers :func:`make_hook`; the serve loop calls
the hook between cycles. Per call the watcher

1. polls a running script hook (its result is downlinked as ``hook_result``);
2. at most every ``limits.poll_interval_s`` scans the exchange directory
   (:class:`flight_bundle.updates.intake.Intake`: complete-file detection and hostile-input refusal);
3. takes at most one ready update through full validation: schema, shapes against the bundle's
   observation and action specs, finite weights (:class:`NumpyPolicy` refuses others), and a
   **dry run** on the recent telemetry the runtime has seen plus ``limits.dry_run_samples``
   observations sampled in [-1, 1] (outputs finite, probabilities that sum to one);
4. commits it (:mod:`flight_bundle.updates.store`: the slot, then one ``os.replace`` of
   ``state.json``) and swaps it in through :meth:`Runtime.swap`, keeping the previous version as
   last-known-good, then moves it to ``archive/``;
5. health-checks the next ``limits.health_cycles`` cycles (no exception, finite
   probabilities, and for a new translator no record refused that the previous one accepts); a
   failure rolls back at once. A restart while on trial counts against
   ``limits.max_trial_restarts``; one more rolls back before the first cycle.

Every outcome becomes an event for the downlink (``{"time_s", "kind", "detail"}``):
``update_accepted``, ``update_rejected``, ``update_confirmed``, ``update_rolled_back``,
``update_restored``, ``hook_result``, ``update_flood`` (rejections past
``limits.max_events_per_scan`` in one scan, summed) and ``update_error`` (the watcher itself
failed; the loop goes on).
"""

from __future__ import annotations

import io
import json
import os
import time
from collections import deque
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from flight_bundle.bundle import read_files
from flight_bundle.inference import NumpyPolicy
from flight_bundle.recommend import Recommender
from flight_bundle.translator import Translator
from flight_bundle.updates.dirwatch import make_notifier
from flight_bundle.updates.hooks import HookRun
from flight_bundle.updates.intake import (
    RESERVED,
    STATE_DIR,
    Intake,
    Ready,
    Rejected,
    ensure_real_dir,
)
from flight_bundle.updates.signature import bundle_id, load_public_key
from flight_bundle.updates.store import SlotRef, StateFile, StateStore, Trial
from schemas.bundle import PolicyMeta
from schemas.errors import PipelineError, TelemetryError, UpdateError
from schemas.telemetry import TranslatorConfig
from schemas.update import (
    UPDATES_FILE,
    BundleUpdateSettings,
    RuntimeConfigUpdate,
    UpdateLimits,
    UpdateManifest,
)

#: Environment variable naming the state directory (default ``EXCHANGE/.state``).
STATE_ENV = "FLIGHT_BUNDLE_STATE"
SWAPPED_KINDS = ("policy", "translator", "config")
#: Fault injection for the crash tests: ``slot`` or ``commit`` kills the process (SIGKILL)
#: right after that step of a swap. Unset in flight.
FAULT_ENV = "FLIGHT_BUNDLE_UPDATE_FAULT"


def _fault(point: str) -> None:
    if os.environ.get(FAULT_ENV) == point:
        import signal

        os.kill(os.getpid(), signal.SIGKILL)


def make_hook(runtime, exchange: Path) -> Callable[[Any], None]:
    """The serve loop's entry point: build the watcher, restore state, return the hook.

    Raises:
        UpdateError: the exchange or state directory cannot be used, or the state is damaged.
    """
    state_dir = os.environ.get(STATE_ENV)
    watcher = UpdateWatcher(runtime, Path(exchange), Path(state_dir) if state_dir else None)
    watcher.restore()
    return watcher.between_cycles


class UpdateWatcher:
    """See the module docstring.

    Args:
        runtime: The :class:`flight_bundle.runtime.Runtime` being served.
        exchange: The exchange directory.
        state_dir: Where slots and ``state.json`` live (default ``exchange/.state``).
        clock: Monotonic clock [s] for polling and patience (injectable for tests).
    """

    def __init__(self, runtime, exchange: Path, state_dir: Path | None = None,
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
        self.limits: UpdateLimits = self.settings.limits
        self.exchange.mkdir(parents=True, exist_ok=True)
        if state_dir is None:
            state_dir = self.exchange / STATE_DIR
            ensure_real_dir(state_dir)
        self.store = StateStore(state_dir)
        self.state: StateFile = self.store.load()
        self.intake = Intake(
            exchange=self.exchange, staging=self.store.staging, limits=self.limits,
            mission=self.mission, bundle_id=self.bundle_id, key=self.key,
            hooks_enabled=self.settings.hooks_enabled,
            last_version=lambda kind: self.state.last_version(kind), clock=clock,
        )
        self.recent_records: deque = deque(maxlen=self.limits.dry_run_records)
        self.recent_obs: deque = deque(maxlen=self.limits.dry_run_records)
        self._last_scan = -float("inf")
        self._last_full_scan = -float("inf")
        self.notifier = (
            make_notifier(self.exchange, self.limits.max_entries + 8, RESERVED)
            if self.limits.event_watch else None
        )
        self._hook: tuple[HookRun, UpdateManifest, str] | None = None
        self._rng = np.random.default_rng(0)
        self._wrap_cycle()

    # -- events ---------------------------------------------------------------------------

    def _event(self, kind: str, detail: dict[str, Any]) -> None:
        self.runtime.event(kind, detail)

    @staticmethod
    def _detail(entry: str, manifest: UpdateManifest | None, status: str, reason: str = ""):
        return {
            "update": entry[:80],
            "kind": manifest.kind if manifest else None,
            "version": manifest.version if manifest else None,
            "status": status,
            "reason": reason[:500],
        }

    # -- observing the cycles -------------------------------------------------------------

    def _wrap_cycle(self) -> None:
        """Wrap ``runtime.cycle`` to keep recent telemetry and judge trial cycles.

        The wrapper is transparent outside a trial. During one, an exception from the cycle
        is caught (it rolls the update back) and the cycle still yields a no-recommendation
        record, so a bad update cannot stop the loop.
        """
        inner = self.runtime.cycle

        def cycle(record):
            if isinstance(record, Mapping):
                self.recent_records.append(dict(record))
            try:
                rec = inner(record)
            except Exception as exc:
                if self.state.trial is None:
                    raise
                self._judge_trial(error=f"{type(exc).__name__}: {exc}", decision=None,
                                  record=record)
                rec = Recommender.no_recommendation(self.runtime.stats.cycles - 1,
                                                    float(self.runtime.clock()),
                                                    [f"cycle failed: {exc}"])
                self.runtime.sink.decision(rec.decision)
                return rec
            obs = rec.decision.get("observation") or {}
            if obs:
                self.recent_obs.append(np.array(list(obs.values()), dtype=float))
            if self.state.trial is not None:
                self._judge_trial(error=None, decision=rec.decision, record=record)
            return rec

        self.runtime.cycle = cycle

    def _judge_trial(self, error: str | None, decision: dict | None, record) -> None:
        trial = self.state.trial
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
            self._event("update_confirmed", {
                "update": entry, "kind": trial.kind, "version": trial.version,
                "status": "confirmed", "reason": f"{self.limits.health_cycles} healthy cycles",
            })

    def _shadow_translate(self, record, decision) -> str | None:
        """A refusal by a new translator counts if the last-known-good one accepts the record."""
        if not isinstance(record, Mapping):
            return None
        try:
            old = self._parts_for("translator", self.state.lkg.get("translator"))["translator"]
            old.translate(record)
        except (PipelineError, KeyError):
            return None
        return f"the new translator refuses a record the previous one accepts: " \
               f"{'; '.join(decision.get('problems') or [])[:300]}"

    # -- the hook -------------------------------------------------------------------------

    def between_cycles(self, runtime=None) -> None:
        """Poll hooks, scan, process at most one update. Never raises."""
        try:
            self._poll_hook()
            now = self.clock()
            if now - self._last_scan < self.limits.poll_interval_s:
                return
            self._last_scan = now
            if self._idle(now):
                return
            self._last_full_scan = now
            busy = self.state.trial is not None or self._hook is not None
            rejected, ready = self.intake.scan(stage=not busy)
            self._report(rejected)
            if ready is not None:
                self._process(ready)
        except Exception as exc:  # the watcher must never take the loop down
            self._event("update_error", {"status": "error",
                                         "reason": f"{type(exc).__name__}: {str(exc)[:400]}"})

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

    def _report(self, rejected: list[Rejected]) -> None:
        cap = self.limits.max_events_per_scan
        for r in rejected[:cap]:
            self._event("update_rejected",
                        {**self._detail(r.entry, r.manifest, "rejected", r.reason),
                         "moved_to": r.moved_to})
        if len(rejected) > cap:
            self._event("update_flood", {
                "status": "rejected", "count": len(rejected) - cap,
                "reason": f"{len(rejected) - cap} more entries rejected in one scan; see "
                          "rejected/*.reason",
            })

    # -- one ready update -----------------------------------------------------------------

    def _process(self, ready: Ready) -> None:
        m = ready.manifest
        try:
            files = {f.name: (ready.staged / f.name).read_bytes() for f in m.files}
            changes = self.build(m.kind, files)
            self.dry_run(m.kind, changes)
        except (PipelineError, ValueError, OSError) as exc:
            reason = str(exc)
            self.state.note(m.kind, m.version, ready.entry, "rejected", reason)
            self.store.commit(self.state)
            r = self.intake.reject(ready.entry, reason, m)
            self.store.collect(self.state)
            self._event("update_rejected",
                        {**self._detail(ready.entry, m, "rejected", reason),
                         "moved_to": r.moved_to})
            return
        ref = self.store.install_slot(ready.staged, m)
        ref = SlotRef(kind=ref.kind, version=ref.version, slot=ref.slot, entry=ready.entry)
        if m.kind == "hook":
            self.state.active["hook"] = ref
            self.state.note(m.kind, m.version, ready.entry, "accepted", "hook started")
            self.store.commit(self.state)
            self._start_hook(ref, m)
            moved = self.intake.archive(ready.entry, "accepted: hook started")
            self._event("update_accepted", {**self._detail(ready.entry, m, "accepted",
                                                           "hook started"), "moved_to": moved})
            return
        _fault("slot")
        previous = self.state.active.get(m.kind)
        self.state.lkg[m.kind] = previous
        self.state.active[m.kind] = ref
        self.state.trial = Trial(kind=m.kind, version=m.version)
        self.state.note(m.kind, m.version, ready.entry, "accepted")
        self.store.commit(self.state)  # the commit point: a restart now runs the new version
        _fault("commit")
        self._apply(changes, f"update {m.kind} v{m.version} ({ready.entry})")
        moved = self.intake.archive(ready.entry, "accepted")
        self.store.collect(self.state)
        self._event("update_accepted", {
            **self._detail(ready.entry, m, "accepted",
                           f"on trial for {self.limits.health_cycles} cycles"),
            "moved_to": moved, "previous": previous.version if previous else "bundle",
        })

    def _apply(self, changes: dict[str, Any], reason: str) -> None:
        limits = changes.pop("_limits", None)
        if changes:
            version = self._version_label()
            self.runtime.swap(reason, version=version, **changes)
        if limits is not None:
            self._set_limits(limits)

    def _set_limits(self, limits: UpdateLimits) -> None:
        self.limits = limits
        self.intake.limits = limits

    def _version_label(self) -> str:
        base = self.runtime.bundle.manifest.bundle_version
        tags = [f"{k}-{r.version}" for k, r in sorted(self.state.active.items())
                if k in SWAPPED_KINDS]
        return "+".join([base, *tags])

    # -- building and dry runs ------------------------------------------------------------

    def build(self, kind: str, files: dict[str, bytes]) -> dict[str, Any]:
        """Parse an update's files into :meth:`Runtime.swap` changes (structural checks).

        Raises:
            UpdateError: invalid schema, shapes that do not fit the specs, non-finite weights.
        """
        bundle = self.runtime.bundle
        try:
            if kind == "policy":
                meta = PolicyMeta.model_validate_json(files["policy.json"])
                with np.load(io.BytesIO(files["policy.npz"]), allow_pickle=False) as npz:
                    arrays = {k: npz[k] for k in npz.files}
                if tuple(meta.observation_names) != bundle.observation_spec.names:
                    raise UpdateError(
                        f"policy.json: observation_names: expected the bundle's "
                        f"{list(bundle.observation_spec.names)}, got {list(meta.observation_names)}"
                    )
                if tuple(meta.action_names) != bundle.action_spec.names:
                    raise UpdateError(
                        f"policy.json: action_names: expected the bundle's "
                        f"{list(bundle.action_spec.names)}, got {list(meta.action_names)}"
                    )
                return {"policy": NumpyPolicy(meta, arrays)}
            if kind == "translator":
                config = TranslatorConfig.model_validate_json(files["translator.json"])
                return {"translator": Translator(config, bundle.observation_spec)}
            if kind == "config":
                cfg = RuntimeConfigUpdate.model_validate_json(files["runtime_config.json"])
                changes: dict[str, Any] = {}
                if cfg.authority is not None:
                    unknown = sorted(set(cfg.authority.actions) - set(bundle.action_spec.names))
                    if unknown:
                        raise UpdateError(
                            f"runtime_config.json: authority.actions: unknown actions {unknown}; "
                            f"known: {list(bundle.action_spec.names)}"
                        )
                    changes["authority"] = cfg.authority
                if cfg.downlink is not None:
                    changes["downlink"] = cfg.downlink
                if cfg.updates is not None:
                    changes["_limits"] = cfg.updates
                if not changes:
                    raise UpdateError("runtime_config.json: changes nothing (all keys absent)")
                return changes
            if kind == "hook":
                compile(files["hook.py"], "hook.py", "exec")
                return {}
        except UpdateError:
            raise
        except (ValidationError, ValueError, OSError, SyntaxError, KeyError) as exc:
            raise UpdateError(f"{kind} update: invalid content: {str(exc)[:400]}") from exc
        except PipelineError as exc:
            raise UpdateError(f"{kind} update: {exc}") from exc
        raise UpdateError(f"update kind {kind!r} is not known to this runtime")

    def dry_run(self, kind: str, changes: dict[str, Any]) -> None:
        """Run the new part on recent telemetry before it is trusted.

        Raises:
            UpdateError: outputs not finite, probabilities not summing to one, or a translator
                that refuses every recent record.
        """
        parts = self.runtime.parts
        if kind == "translator":
            translator = changes["translator"]
            records = list(self.recent_records)
            obs, problems = [], []
            for record in records:
                try:
                    t = translator.translate(record)
                except TelemetryError as exc:
                    problems.append(str(exc))
                    continue
                if t.observation.shape != (parts.observation_spec.size,) or not np.all(
                    np.isfinite(t.observation)
                ):
                    raise UpdateError(f"dry run: translator gave observation "
                                      f"{t.observation.tolist()} (expected "
                                      f"{parts.observation_spec.size} finite values)")
                obs.append(t.observation)
            if records and not obs:
                raise UpdateError(f"dry run: the new translator refuses all {len(records)} "
                                  f"recent telemetry records, e.g. {problems[0][:300]}")
            self._check_policy(parts.policy, obs, "current policy on the new translator")
        elif kind == "policy":
            self._check_policy(changes["policy"], list(self.recent_obs), "new policy")
        elif kind == "config" and "authority" in changes:
            for action in parts.policy.action_names:
                changes["authority"].of(action)

    def _check_policy(self, policy: NumpyPolicy, recent: list, what: str) -> None:
        n = policy.observation_size
        samples = self._rng.uniform(-1.0, 1.0, size=(self.limits.dry_run_samples, n))
        batch = np.vstack([np.asarray(recent, dtype=float).reshape(-1, n), samples])
        with np.errstate(all="ignore"):
            probs = policy.probs(batch)
        shape = (len(batch), len(policy.action_names))
        if probs.shape != shape:
            raise UpdateError(f"dry run: {what}: probabilities of shape {probs.shape}, "
                              f"expected {shape}")
        bad = ~np.all(np.isfinite(probs), axis=1)
        if bad.any():
            first = int(np.argmax(bad))
            src = "recent telemetry" if first < len(recent) else "sampled input"
            raise UpdateError(
                f"dry run: {what} gives non-finite action probabilities on {int(bad.sum())} of "
                f"{len(batch)} observations ({len(recent)} from recent telemetry), first on "
                f"{src} #{first}; refused"
            )
        sums = probs.sum(axis=1)
        if np.any(np.abs(sums - 1.0) > 1e-6) or np.any(probs < 0):
            raise UpdateError(f"dry run: {what}: probabilities do not sum to 1 "
                              f"(worst {float(sums[np.argmax(np.abs(sums - 1))]):.6g})")

    # -- rollback and restore -------------------------------------------------------------

    def _parts_for(self, kind: str, ref: SlotRef | None) -> dict[str, Any]:
        """Swap changes for a slot, or for the bundle's own files when ``ref`` is None."""
        bundle = self.runtime.bundle
        if ref is None:
            if kind == "policy":
                return {"policy": bundle.policy}
            if kind == "translator":
                return {"translator": Translator(bundle.translator, bundle.observation_spec)}
            return {"authority": bundle.authority, "downlink": bundle.downlink,
                    "_limits": self.settings.limits}
        _manifest, files = self.store.read_slot(ref)
        changes = self.build(kind, files)
        if kind == "config":  # a config update replaces only what it names
            base = self._parts_for("config", None)
            changes = {**base, **changes}
        return changes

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
        self._apply(self._parts_for(kind, good),
                    f"rollback {kind} v{trial.version}: {reason[:200]}")
        self.store.collect(self.state)
        self._event("update_rolled_back", {
            "update": bad.entry if bad else "", "kind": kind, "version": trial.version,
            "status": "rolled_back", "reason": reason[:500],
            "restored": good.version if good else "bundle",
        })

    def restore(self) -> None:
        """At start-up: count a restart during a trial, then bring back the committed state."""
        if self.store.recovered_from:
            self._event("update_error", {"status": "recovered",
                                         "reason": "state.json unreadable; used state.prev.json"})
        trial = self.state.trial
        if trial is not None:
            trial.restarts += 1
            self.store.commit(self.state)
        hook = self.state.active.pop("hook", None)
        if hook is not None:  # a restart interrupted it; hooks are never run twice
            self.state.note("hook", hook.version, hook.entry, "hook_interrupted")
            self.store.commit(self.state)
            self._event("hook_result", {
                "update": hook.entry, "kind": "hook", "version": hook.version,
                "status": "interrupted", "returncode": None, "duration_s": None,
                "stdout": "", "stderr": "the serve process restarted while the hook ran",
            })
        changes: dict[str, Any] = {}
        restored = {}
        for kind in SWAPPED_KINDS:
            ref = self.state.active.get(kind)
            if ref is None:
                continue
            if trial is not None and trial.kind == kind and \
                    trial.restarts > self.limits.max_trial_restarts:
                continue  # rolled back below
            try:
                changes.update(self._parts_for(kind, ref))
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
                self._event("update_rolled_back", {
                    "update": ref.entry, "kind": kind, "version": ref.version,
                    "status": "rolled_back", "reason": f"slot unusable at start-up: {exc}",
                    "restored": fallback.version if fallback else "bundle",
                })
                if fallback is not None:
                    changes.update(self._parts_for(kind, fallback))
        if changes:
            self._apply(changes, f"restore {restored}")
        self.store.collect(self.state)
        if trial is not None and self.state.trial is not None and \
                trial.restarts > self.limits.max_trial_restarts:
            self.rollback(f"restarted {trial.restarts} time(s) while on trial (more than "
                          f"{self.limits.max_trial_restarts} allowed)")
        self._event("update_restored", {
            "status": "restored", "versions": json.dumps(self.state.versions, sort_keys=True),
            "active": json.dumps({k: r.version for k, r in self.state.active.items()},
                                 sort_keys=True),
            "trial": self.state.trial.kind if self.state.trial else None,
            "key_id": self.key.key_id if self.key else None,
            "hooks_enabled": self.settings.hooks_enabled,
        })

    # -- hooks ----------------------------------------------------------------------------

    def _start_hook(self, ref: SlotRef, m: UpdateManifest) -> None:
        slot = self.store.slots / ref.slot
        run = HookRun(
            slot / "hook.py", self.store.root / "hooks" / f"hook-{m.version}",
            timeout_s=self.limits.hook_timeout_s, output_bytes=self.limits.hook_output_bytes,
            env={"HOOK_MISSION": self.mission, "HOOK_VERSION": str(m.version),
                 "HOOK_BUNDLE": str(self.runtime.bundle.source)},
        )
        self._hook = (run, m, ref.entry)

    def _poll_hook(self) -> None:
        if self._hook is None:
            return
        run, m, entry = self._hook
        result = run.poll()
        if result is None:
            return
        self._hook = None
        status = "timed_out" if result.timed_out else ("ok" if result.returncode == 0 else
                                                       "failed")
        self.state.active.pop("hook", None)
        self.state.note("hook", m.version, entry, f"hook_{status}")
        self.store.commit(self.state)
        self.store.collect(self.state)
        self._event("hook_result", {
            "update": entry, "kind": "hook", "version": m.version, "status": status,
            "returncode": result.returncode, "duration_s": result.duration_s,
            "stdout": result.stdout, "stderr": result.stderr,
        })
