"""The onboard runtime: one object holding what a cycle uses, with one swap point.

:class:`Runtime` owns the policy, the translator and the config (authority, instructions,
downlink settings). A cycle (:meth:`Runtime.cycle`) translates one record, infers, recommends
and hands the records to the sink. Between cycles the serve loop calls
:meth:`Runtime.between_cycles`, which runs the registered hooks (the update watcher is one);
a hook changes the runtime only through :meth:`Runtime.swap`, so a cycle never sees half an
update. Every ``recommend`` decision is also noted in :attr:`Runtime.pending`, the table an
operator's approval is judged against (:mod:`flight_bundle.approvals`);
:meth:`Runtime.command_approved` commands the approved ones.
"""

from __future__ import annotations

import json
import math
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import TypeVar

from flight_bundle.approvals import PendingDecisions, Verdict
from flight_bundle.bundle import Bundle
from flight_bundle.inference import NumpyPolicy
from flight_bundle.lstm import STATE_RESET_NOTE, CarriedState, carried_state
from flight_bundle.recommend import EventRecord, Recommendation, Recommender
from flight_bundle.records import RefusedRecordError
from flight_bundle.sink import Sink
from flight_bundle.translator import UNITS_KEY, Translator
from flight_bundle.unit_book import UnitBook
from schemas.bundle import AuthoritySettings, DownlinkConfig
from schemas.errors import BundleError, PipelineError
from schemas.specs import ObservationSpec
from schemas.update import UPDATES_FILE, ApprovalSettings, BundleUpdateSettings

Hook = Callable[["Runtime"], None]
_Record = TypeVar("_Record")

#: Reasons for a record the translator refuses, by the first matching phrase of its message
#: (in this order; a record with several problems is counted once, under the first).
TRANSLATION_REASONS = (
    ("missing from the record", "missing_column"),
    ("says its unit is", "unit_mismatch"),
    ("is not finite", "non_finite"),
    ("expected a number", "not_a_number"),
    ("outside the valid range", "out_of_range"),
    ("header must map", "bad_units_header"),
    ("is stale", "stale_signal"),
    ("is missing: no value received", "stale_signal"),
    ("is void", "void_signal"),
    ("quaternion (columns", "bad_quaternion"),
    ("integer decoding", "bad_integer"),
    ("not one of the declared states", "unknown_state"),
    ("never by position", "not_object"),
)
#: A reason's count is also sent as an ``input_refused`` event when it reaches one of these.
_REPORT_AT = frozenset(10**k for k in range(10))
#: [s] Shortest interval between two ``input_dropped`` events.
DROP_EVENT_EVERY_S = 1.0


def refusal_reason(exc: BaseException) -> str:
    """The counted reason of a refused record."""
    if isinstance(exc, RefusedRecordError):
        return exc.reason
    if not isinstance(exc, PipelineError):
        return "internal_error"
    text = str(exc)
    for phrase, reason in TRANSLATION_REASONS:
        if phrase in text:
            return reason
    return "translation"


@dataclass(frozen=True)
class RuntimeParts:
    """Everything a cycle reads; replaced whole by :meth:`Runtime.swap`.

    Attributes:
        policy: The numpy policy.
        translator: The telemetry translator.
        observation_spec: The observation the policy consumes.
        instructions: Operator instructions per action.
        authority: Authority per action.
        downlink: Downlink settings.
        version: A label for what is running (bundle version, then update ids).
        approvals: Who may approve recommendations, and the approval path's bounds.
    """

    policy: NumpyPolicy
    translator: Translator
    observation_spec: ObservationSpec
    instructions: dict[str, tuple[str, ...]]
    authority: AuthoritySettings
    downlink: DownlinkConfig
    version: str
    approvals: ApprovalSettings = ApprovalSettings()


@dataclass
class Stats:
    """Counts of a serving run, reported in every health event.

    Attributes:
        cycle_us: [us] Duration of each of the most recent cycles.
    """

    cycles: int = 0
    recommendations: int = 0
    refused: int = 0
    #: Refused records by reason (a key of :data:`~flight_bundle.records.REASONS` or of
    #: :data:`TRANSLATION_REASONS`); the values sum to ``refused``.
    refused_by_reason: dict[str, int] = field(default_factory=dict)
    #: Datagrams the kernel dropped before the loop could read them (socket statistics).
    dropped: int = 0
    #: CSV header cells refused (a duplicated name, a malformed cell), the rest being served.
    columns_refused: int = 0
    commands: int = 0
    #: Operators' approvals that commanded their action, and those refused.
    approved: int = 0
    approvals_refused: int = 0
    hook_errors: int = 0
    internal_errors: int = 0
    sink_errors: int = 0
    cycle_us: deque[float] = field(default_factory=lambda: deque(maxlen=1000))


class Runtime:
    """The policy, translator and config of a running bundle, and the cycle that uses them.

    Args:
        bundle: A verified bundle.
        sink: Where decision and event records go (the downlink encoder or JSON lines).
        clock: Wall clock for events (seconds); never a record's time.
    """

    def __init__(self, bundle: Bundle, sink: Sink, clock: Callable[[], float] = time.time):
        self.bundle = bundle
        self.sink = sink
        self.clock = clock
        self.hooks: list[Hook] = []
        #: Called with each health line (JSON) besides the sink, e.g. to print it to stderr.
        self.log: Callable[[str], None] | None = None
        #: Called with every cycle's :class:`Recommendation` (e.g. the operator console).
        self.observers: list[Callable[[Recommendation], None]] = []
        #: Called with every command an operator's approval gave (e.g. the operator console).
        self.approved_observers: list[Callable[[EventRecord], None]] = []
        self.stats = Stats()
        self.parts = RuntimeParts(
            policy=bundle.policy,
            translator=Translator(bundle.translator, bundle.observation_spec),
            observation_spec=bundle.observation_spec,
            instructions=bundle.instructions,
            authority=bundle.authority,
            downlink=bundle.downlink,
            version=bundle.manifest.bundle_version,
            approvals=bundle_update_settings(bundle).approvals,
        )
        #: A recurrent policy's hidden state, carried between cycles (None for a feedforward one).
        self._carried: CarriedState | None = carried_state(self.parts.policy)
        #: Times that state was zeroed (a policy swap, a cycle without an observation).
        self.policy_state_resets = 0
        self._recommender = self._make_recommender(self.parts, self._carried)
        #: The recent ``recommend`` decisions an operator may approve.
        self.pending = PendingDecisions(self.parts.approvals.max_pending)
        #: Commands decided between cycles (approved ones), for the serve loop to send to the
        #: bus computer; the oldest are dropped if nobody takes them (they are in the outbox).
        self.outgoing: deque[EventRecord] = deque(maxlen=256)
        self._book = (self.parts.translator, UnitBook(self.parts.translator.config))
        #: [s] The mission time of the last record with a valid time (stamps refused records).
        self.last_time_s: float | None = None
        self._dropped_reported = 0
        self._dropped_at = float("-inf")

    @staticmethod
    def _make_recommender(parts: RuntimeParts, carried: CarriedState | None) -> Recommender:
        return Recommender(carried or parts.policy, parts.observation_spec, parts.instructions,
                           parts.authority)

    # -- the swap point ---------------------------------------------------------------------

    def swap(self, reason: str, **changes: object) -> RuntimeParts:
        """Replace parts of the runtime between cycles; returns the previous parts (rollback).

        Args:
            reason: Why (goes into the ``swap`` event record).
            **changes: Fields of :class:`RuntimeParts`.

        Raises:
            TelemetryError / BundleError: the new parts do not fit together; nothing changed.
        """
        old = self.parts
        new = replace(old, **changes)
        if new.policy.observation_names != new.observation_spec.names:
            raise BundleError(
                f"swap ({reason}): the policy takes {list(new.policy.observation_names)} but the "
                f"observation spec is {list(new.observation_spec.names)}; nothing was swapped"
            )
        carried, state_reset = self._carried, False
        if new.policy is not old.policy:  # a recurrent policy starts from the zero state
            carried = carried_state(new.policy)
            state_reset = carried is not None or self._carried is not None
            self.policy_state_resets += int(state_reset)
        recommender = self._make_recommender(new, carried)
        self.parts, self._recommender, self._carried = new, recommender, carried
        if new.approvals.max_pending != self.pending.size:
            self.pending.resize(new.approvals.max_pending)
        self.sink.event(
            {
                "time_s": float(self.clock()),
                "kind": "swap",
                "detail": {"reason": reason, "from": old.version, "to": new.version,
                           "changed": sorted(changes),
                           **({"policy_state": "reset"} if state_reset else {})},
            }
        )
        return old

    def between_cycles(self) -> None:
        """Run every hook; a failing hook is reported as an event and never stops the loop."""
        for hook in list(self.hooks):
            try:
                hook(self)
            except Exception as exc:  # a hook must never stop the loop
                self.stats.hook_errors += 1
                self.event("hook_error", {"hook": getattr(hook, "__name__", repr(hook)),
                                          "error": f"{type(exc).__name__}: {exc}"})

    def event(self, kind: str, detail: Mapping[str, object], time_s: float | None = None) -> None:
        """Hand an event record (``{"time_s", "kind", "detail"}``) to the sink."""
        record: EventRecord = {"time_s": float(self.clock() if time_s is None else time_s),
                               "kind": kind, "detail": detail}
        self._emit(self.sink.event, record)

    # -- one cycle --------------------------------------------------------------------------

    def cycle(self, record: Mapping[str, object] | PipelineError) -> Recommendation:
        """Translate, infer, recommend, emit. Never raises for a bad record.

        Args:
            record: A parsed telemetry record, or the error that parsing it raised.
        """
        start = time.perf_counter()
        stats = self.stats
        cycle = stats.cycles
        stats.cycles += 1
        parts = self.parts
        try:
            if isinstance(record, PipelineError):
                raise record
            if isinstance(record, Mapping) and UNITS_KEY in record:
                record = self._units(parts).apply(record)
            translation = parts.translator.translate(record)
            if translation.time_s is None:
                raise RefusedRecordError(
                    "no_time", "telemetry: the bundle's translator maps no time column, and a "
                    "record is never stamped with the wall clock"
                )
            time_s = translation.time_s
            rec = self._recommender.recommend(cycle, time_s, translation)
            self.pending.note(rec.decision)
            self.last_time_s = time_s
            stats.recommendations += 1
        except Exception as exc:  # a bad record (or a defect) must not stop the loop
            rec = self._refuse(cycle, record, exc)
        self._emit(self.sink.decision, rec.decision)
        if rec.command is not None:
            stats.commands += 1
            self._emit(self.sink.event, rec.command)
        stats.cycle_us.append((time.perf_counter() - start) * 1e6)
        for observe in self.observers:
            self._emit(observe, rec)
        if stats.cycles % parts.downlink.health_every_cycles == 0:
            self.health()
        return rec

    def _units(self, parts: RuntimeParts) -> UnitBook:
        if self._book[0] is not parts.translator:  # a swap brought another translator
            self._book = (parts.translator, UnitBook(parts.translator.config))
        return self._book[1]

    def _refuse(self, cycle: int, record: object, exc: Exception) -> Recommendation:
        """No recommendation for a refused record, counted by reason."""
        stats = self.stats
        reason = refusal_reason(exc)
        stats.refused += 1
        count = stats.refused_by_reason[reason] = stats.refused_by_reason.get(reason, 0) + 1
        if isinstance(exc, PipelineError):
            problem = str(exc)
        else:
            stats.internal_errors += 1
            problem = f"internal error while translating: {type(exc).__name__}: {exc}"
        received = _numbers(record, self.parts.translator) if isinstance(record, Mapping) else {}
        time_s, stamped = self._time_of(received)
        problems = [problem] if stamped else [
            problem, "no valid record time: stamped with the last valid record's mission time"
        ]
        if self._carried is not None and self._carried.reset():  # no observation: a gap
            self.policy_state_resets += 1
            problems.append(STATE_RESET_NOTE)
        if count in _REPORT_AT:
            self.event("input_refused", {"reason": reason, "count": count, "latest": problem[:300]})
        return Recommender.no_recommendation(cycle, time_s, problems, received)

    def command_approved(self, verdicts: list[Verdict]) -> None:
        """Command the actions of accepted approvals and send every refusal with why.

        An accepted approval's ``command`` event is the autonomous one's (``cycle``,
        ``action``, ``action_index``) plus who approved it (``approved_by``, ``approval``) and
        the decision's time (``decided_s``); it is also queued in :attr:`outgoing` for the
        bus computer. A refusal is an ``approval_refused`` event.
        """
        names = self.parts.policy.action_names
        for v in verdicts:
            a = v.approval
            if v.accepted:
                entry = self.pending.get(a.cycle)
                if entry is not None:
                    self.pending.mark_commanded(entry[2], a.id)
                record: EventRecord = {
                    "time_s": float(self.clock()), "kind": "command",
                    "detail": {"cycle": a.cycle, "action": a.action,
                               "action_index": names.index(a.action), "approved_by": a.operator,
                               "approval": a.id, "decided_s": a.time_s},
                }
                self.stats.commands += 1
                self.stats.approved += 1
                self._emit(self.sink.event, record)
                self.outgoing.append(record)
                for observe in self.approved_observers:
                    self._emit(observe, record)
            else:
                self.stats.approvals_refused += 1
                self.event("approval_refused", {
                    "approval": a.id, "cycle": a.cycle, "action": a.action[:64],
                    "operator": a.operator, "reason": v.reason, "why": v.why[:200],
                })

    def note_dropped(self, total: int, flush: bool = False) -> None:
        """Record the source's running count of dropped inputs; a rise is an
        ``input_dropped`` event, at most one per :data:`DROP_EVENT_EVERY_S` (or on ``flush``)."""
        self.stats.dropped = max(self.stats.dropped, total)
        new = self.stats.dropped - self._dropped_reported
        now = time.monotonic()
        if new > 0 and (flush or now - self._dropped_at >= DROP_EVENT_EVERY_S):
            self.event("input_dropped", {"total": self.stats.dropped, "new": new})
            self._dropped_reported, self._dropped_at = self.stats.dropped, now

    def note_header(self, source: str, problems: Mapping[str, str]) -> None:
        """CSV header cells refused (the rest of the file is served): counted and sent."""
        self.stats.columns_refused += len(problems)
        self.event("csv_header", {"source": source, "refused": dict(problems)})

    def _emit(self, send: Callable[[_Record], None], record: _Record) -> None:
        """Hand a record to the sink or an observer; a failure is counted and logged, never
        fatal."""
        try:
            send(record)
        except Exception as exc:  # disk full, encoder defect: the loop goes on
            self.stats.sink_errors += 1
            if self.log is not None:
                self.log(f"sink error: {type(exc).__name__}: {exc}")

    def _time_of(self, received: dict[str, float]) -> tuple[float, bool]:
        """(time for a refused record's decision, whether the record gave it)."""
        for col in self.parts.translator.config.columns:
            if col.signal == "time" and col.column in received:
                return self.parts.translator.clock.peek(received[col.column] * col.si_factor), True
        return (0.0 if self.last_time_s is None else self.last_time_s), False

    def health(self) -> dict[str, object]:
        """Emit (and return) a health event: counts, cycle time, memory."""
        stats = self.stats
        times = sorted(stats.cycle_us)
        detail = {
            "version": self.parts.version,
            "cycles": stats.cycles,
            "recommendations": stats.recommendations,
            "refused": stats.refused,
            "refused_by_reason": dict(sorted(stats.refused_by_reason.items())),
            "dropped": stats.dropped,
            "columns_refused": stats.columns_refused,
            "commands": stats.commands,
            "approved": stats.approved,
            "approvals_refused": stats.approvals_refused,
            "hook_errors": stats.hook_errors,
            "internal_errors": stats.internal_errors,
            "sink_errors": stats.sink_errors,
            "median_cycle_us": times[len(times) // 2] if times else None,
            "max_rss_kib": max_rss_kib(),
        }
        if self._carried is not None:
            detail["policy_state_resets"] = self.policy_state_resets
        self.event("health", detail)
        if self.log is not None:
            self.log("health " + json.dumps(detail))
        return detail


def bundle_update_settings(bundle: Bundle) -> BundleUpdateSettings:
    """The bundle's ``updates.json`` (defaults when it has none).

    Raises:
        BundleError: the file is there and invalid.
    """
    raw = bundle.files.get(UPDATES_FILE)
    if raw is None:
        return BundleUpdateSettings()
    try:
        return BundleUpdateSettings.model_validate_json(raw)
    except ValueError as exc:
        raise BundleError(f"{bundle.source}: {UPDATES_FILE}: invalid ({str(exc)[:300]})") from exc


def _numbers(record: Mapping[str, object], translator: Translator) -> dict[str, float]:
    """The record's configured columns that are finite numbers, as received (for a refused
    cycle; raw counts decoded and scaled to their declared unit); other keys are not
    carried, whatever they hold."""
    out = {}
    for col in translator.config.columns:
        value = record.get(col.column)
        if value is None or isinstance(value, Mapping | list):
            continue
        if col.raw:
            number = translator.carried_value(col.column, value)
            if number is not None:
                out[col.column] = number
            continue
        try:
            number = float(value)  # type: ignore[arg-type]
        except (TypeError, ValueError, OverflowError):
            continue
        if math.isfinite(number):
            out[col.column] = number
    return out


def max_rss_kib() -> int | None:
    """Peak resident memory of this process [KiB] (Linux ``VmHWM``), None elsewhere."""
    try:
        with open("/proc/self/status", encoding="ascii") as fh:
            for line in fh:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None
