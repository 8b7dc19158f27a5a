"""The state folders swapped for links after the watcher's check: an update is still staged,
installed and committed in the real folders, and nothing reaches the link's target."""

from __future__ import annotations

import os

from tests.flight_bundle.updates.kit import drop, events, make_watcher
from tests.flight_bundle.updates.test_exchange_faults import _good


def test_staging_and_slots_swapped_for_links_after_the_check_take_nothing_outside(kit, monkeypatch):
    runtime, watcher = make_watcher(kit)
    state, outside = kit["exchange"] / ".state", kit["tmp"] / "outside"
    outside.mkdir()
    monkeypatch.setattr(watcher.store, "check", lambda: None)  # lose the race every time
    for sub in ("staging", "slots"):
        os.rename(state / sub, kit["tmp"] / f"{sub}.orig")
        os.symlink(outside, state / sub)
    drop(_good(kit, "p2", 2), kit["exchange"])
    watcher.between_cycles()
    acc = events(kit["tmp"] / "outbox", "update_accepted")
    assert [e["detail"]["version"] for e in acc] == [2]
    assert list(outside.iterdir()) == []
    assert (kit["tmp"] / "slots.orig" / "policy-2").is_dir()  # installed in the real folder
    assert watcher.state.active["policy"].version == 2
