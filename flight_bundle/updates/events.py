"""Acknowledgement of drop-in updates: every outcome becomes an event for the downlink.

An event is ``{"time_s", "kind", "detail"}`` (:meth:`flight_bundle.runtime.Runtime.event`).
The kinds the update system sends:

* ``update_accepted``, ``update_rejected``, ``update_confirmed``, ``update_rolled_back``,
  ``update_restored``: one update's fate (its entry, kind, version, status, reason; an
  approval file's adds ``operator``, ``approved``, ``refused``; an authority update's adds
  ``authority``, each action's level, phase and evidence head);
* ``approval_refused``: one approval of an approval file refused (``approval``, ``cycle``,
  ``action``, ``operator``, ``reason``, ``why``); an accepted one is a ``command`` event
  (:meth:`flight_bundle.runtime.Runtime.command_approved`);
* ``update_leftover``: a copy of an update decided and acknowledged before (its move out of
  the exchange directory failed or was cut short) was moved now; not a second outcome;
* ``hook_result``: a script hook's exit status and the head of its output;
* ``update_flood``: rejections past ``limits.max_events_per_scan`` in one scan, summed;
* ``update_error``: the watcher itself failed (the loop goes on; ``count`` says how often),
  its state was recovered, or (status ``refused``) the exchange directory's own folders were
  tampered with.

Operators and tests read them by these names, so the kinds and the detail keys are a contract.
"""

from __future__ import annotations

from collections.abc import Mapping

from flight_bundle.runtime import Runtime
from flight_bundle.updates.intake import Rejected
from schemas.update import UpdateManifest

#: Longest entry name and reason an event carries (the exchange directory is hostile input).
ENTRY_CHARS = 80
REASON_CHARS = 500


def detail(entry: str, manifest: UpdateManifest | None, status: str,
           reason: str = "") -> dict[str, object]:
    """The common detail of an event about one update."""
    return {
        "update": entry[:ENTRY_CHARS],
        "kind": manifest.kind if manifest else None,
        "version": manifest.version if manifest else None,
        "status": status,
        "reason": reason[:REASON_CHARS],
    }


class UpdateEvents:
    """Sends the update system's events through the runtime (to its sink).

    Args:
        runtime: The runtime being served.
    """

    def __init__(self, runtime: Runtime):
        self.runtime = runtime
        self._last_failure = ""
        self._repeats = 0

    def emit(self, kind: str, fields: Mapping[str, object]) -> None:
        """One event of ``kind`` with ``fields`` as its detail."""
        self.runtime.event(kind, dict(fields))

    def rejected(self, entry: str, manifest: UpdateManifest | None, reason: str,
                 moved_to: str | None) -> None:
        """``update_rejected``: the entry, why, and where it was moved."""
        self.emit("update_rejected",
                  {**detail(entry, manifest, "rejected", reason), "moved_to": moved_to})

    def report(self, rejections: list[Rejected], cap: int) -> None:
        """The rejections of one scan: the first ``cap`` one by one, the rest as one count."""
        for r in rejections[:cap]:
            self.rejected(r.entry, r.manifest, r.reason, r.moved_to)
        if len(rejections) > cap:
            self.emit("update_flood", {
                "status": "rejected", "count": len(rejections) - cap,
                "reason": f"{len(rejections) - cap} more entries rejected in one scan; see "
                          "rejected/*.reason",
            })

    def failed(self, exc: Exception) -> None:
        """``update_error``: the watcher itself failed; the serve loop goes on.

        The same failure again and again (a state folder replaced, a full disk) is sent the
        1st, 2nd, 4th, 8th ... time, with its ``count``, so it cannot flood the downlink.
        """
        reason = f"{type(exc).__name__}: {str(exc)[:400]}"
        if reason != self._last_failure:
            self._last_failure, self._repeats = reason, 0
        self._repeats += 1
        if self._repeats & (self._repeats - 1) == 0:
            self.emit("update_error", {"status": "error", "reason": reason,
                                       "count": self._repeats})

    def refused(self, reason: str) -> None:
        """``update_error`` with status ``refused``: the exchange directory was tampered with
        (a reserved folder replaced by a link) and the watcher refused to follow it."""
        self.emit("update_error", {"status": "refused", "reason": reason[:REASON_CHARS]})
