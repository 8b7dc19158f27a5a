"""Approvals processed per second onboard: the rules alone, and the whole watcher path.

Prints, for files of 1, 16 and 128 approvals of consecutive decisions of one standing
recommendation (one is commanded, the rest are refused as duplicates after every other rule
was checked; a file whose recommendation stands from the previous file commands none):

* the rules alone (``judge_file`` against a table of 1024 pending decisions);
* the whole path of one file through the update watcher: scan, signature check, copy to the
  state directory and re-hash, parse, judge, the fsync'd commit of ``state.json``, the
  command and refusal events, the move to ``archive/`` and the acknowledgement.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/approvals.py
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path


def _rules_rate(n: int, repeats: int = 200) -> float:
    from flight_bundle.approvals import PendingDecisions, judge_file
    from schemas.bundle import AuthoritySettings
    from schemas.update import Approval, ApprovalSettings

    table = PendingDecisions(1024)
    for c in range(2000):
        table.note({"cycle": c, "time_s": 10.0 * c, "action": "charge", "approval": "pending"})
    batch = [Approval(id=f"{i:016x}", cycle=2000 - n + i, time_s=10.0 * (2000 - n + i),
                      action="charge", operator="alice", expires_s=30000.0) for i in range(n)]
    seen = {f"{i:016x}" for i in range(10_000, 11_024)}
    settings, authority = ApprovalSettings(), AuthoritySettings()
    t0 = time.perf_counter()
    for _ in range(repeats):
        judge_file(batch, table=table, seen=seen, signer="alice", now_s=20000.0,
                   authority=authority, settings=settings)
    return n * repeats / (time.perf_counter() - t0)


def _watcher_path(n: int, files: int = 5) -> tuple[float, float]:
    """(median ms per file, approvals per second) through the update watcher."""
    from schemas.loader import load_mission
    from tests.flight_bundle.updates.approval_kit import approval_kit, approve, run_cycles, send
    from tests.flight_bundle.updates.kit import Clock, events, make_watcher

    mission = load_mission(Path(__file__).resolve().parents[1] / "missions" / "lime.yaml")
    times = []
    with tempfile.TemporaryDirectory() as tmp:
        kit = approval_kit(Path(tmp), mission)
        clock = Clock()
        runtime, watcher = make_watcher(kit, clock=clock)
        for k in range(files):
            decisions = run_cycles(runtime, n, t0=10_000.0 * k, dt=0.01)
            send(kit, [approve(d) for d in decisions], name=f"pass-{k}")
            clock.t += 1.0
            t0 = time.perf_counter()
            watcher.between_cycles()
            times.append(time.perf_counter() - t0)
        acks = [e for e in events(kit["tmp"] / "outbox")
                if e["kind"] in ("update_accepted", "update_rejected")]
        assert len(acks) == files, "every file is acknowledged"
        judged = sum(e["detail"].get("approved", 0) + e["detail"].get("refused", 0)
                     for e in acks)
        assert judged == n * files, "every approval is judged"
    ms = statistics.median(times) * 1e3
    return ms, n / (ms / 1e3)


def main() -> None:
    print("approvals per file | rules alone [approvals/s] | watcher path [ms/file] "
          "| watcher path [approvals/s]")
    for n in (1, 16, 128):
        rules = _rules_rate(n)
        ms, rate = _watcher_path(n)
        print(f"{n:18d} | {rules:25,.0f} | {ms:22.2f} | {rate:26,.0f}")


if __name__ == "__main__":
    main()
