"""Script hooks: run once in a child process with a time limit, output downlinked."""

from __future__ import annotations

import time

from tests.flight_bundle.updates.kit import (
    FAST,
    drop,
    events,
    make,
    make_watcher,
)


def test_hook_runs_in_a_child_with_a_time_limit_and_its_output_is_downlinked(kit):
    runtime, watcher = make_watcher(kit, hooks=True)
    make("hook", {"hook.py": b"import os\nprint('hello from', os.environ['HOOK_MISSION'])\n"},
         kit["bundle"], kit["keys"], kit["tmp"] / "h1", version=1)
    drop(kit["tmp"] / "h1", kit["exchange"])
    watcher.between_cycles()
    make("hook", {"hook.py": b"import time\nprint('stuck', flush=True)\ntime.sleep(60)\n"},
         kit["bundle"], kit["keys"], kit["tmp"] / "h2", version=2)
    deadline = time.monotonic() + 5
    while not events(kit["tmp"] / "outbox", "hook_result") and time.monotonic() < deadline:
        time.sleep(0.02)
        watcher.between_cycles()
    first = events(kit["tmp"] / "outbox", "hook_result")[0]["detail"]
    assert first["status"] == "ok" and first["stdout"].strip() == "hello from lime"
    drop(kit["tmp"] / "h2", kit["exchange"])
    start = time.monotonic()
    while len(events(kit["tmp"] / "outbox", "hook_result")) < 2 and time.monotonic() - start < 8:
        time.sleep(0.05)
        watcher.between_cycles()
    second = events(kit["tmp"] / "outbox", "hook_result")[1]["detail"]
    assert second["status"] == "timed_out" and "stuck" in second["stdout"]
    assert FAST.hook_timeout_s <= time.monotonic() - start < FAST.hook_timeout_s + 3
