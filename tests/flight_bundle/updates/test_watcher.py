"""The scan loop: inotify skips idle scans but never a drop; without it every poll scans."""

from __future__ import annotations

import pytest

from tests.flight_bundle.updates.kit import (
    Clock,
    drop,
    events,
    make,
    make_watcher,
    policy_files,
)


def test_inotify_skips_idle_scans_but_not_a_drop(kit):
    from flight_bundle.updates.dirwatch import make_notifier

    if make_notifier(kit["exchange"]) is None:
        pytest.skip("no inotify on this platform")
    clock = Clock()
    runtime, watcher = make_watcher(kit, clock=clock)
    assert watcher.notifier is not None
    scans = []
    real = watcher.intake.scan
    watcher.intake.scan = lambda stage=True: scans.append(clock.t) or real(stage)
    for _ in range(5):  # empty and idle: one scan, then nothing until the fallback is due
        clock.t += 1.0
        watcher.between_cycles()
    assert len(scans) == 1
    npz, meta = policy_files(kit["mission"], seed=4)
    make("policy", {"policy.npz": npz, "policy.json": meta}, kit["bundle"], kit["keys"],
         kit["tmp"] / "p4", version=4)
    drop(kit["tmp"] / "p4", kit["exchange"])
    clock.t += 1.0
    watcher.between_cycles()  # the drop is seen at once, not at the next full scan
    assert len(scans) == 2
    assert [e["detail"]["version"] for e in events(kit["tmp"] / "outbox", "update_accepted")] == [4]
    clock.t += watcher.limits.full_scan_interval_s + 1
    watcher.between_cycles()  # the fallback full scan (a network mount sends no events)
    assert len(scans) == 3


def test_without_event_watch_every_poll_scans(kit):
    clock = Clock()
    runtime, watcher = make_watcher(kit, clock=clock)
    watcher.notifier = None  # as on a platform without inotify, or limits.event_watch false
    scans = []
    real = watcher.intake.scan
    watcher.intake.scan = lambda stage=True: scans.append(clock.t) or real(stage)
    for _ in range(3):
        clock.t += 1.0
        watcher.between_cycles()
    assert len(scans) == 3
