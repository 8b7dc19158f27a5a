"""The exchange directory under attack and under faults: links planted in its own folders, files
altered after signing, a full or read-only state, exchange or outbox. Nothing leaves the
exchange directory, nothing waits silently, the loop goes on."""

from __future__ import annotations

import errno
import os

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tests.flight_bundle.updates.kit import drop, events, make, make_watcher, policy_files, record


def _good(kit, name, version, seed=1):
    npz, meta = policy_files(kit["mission"], seed=seed)
    make("policy", {"policy.npz": npz, "policy.json": meta}, kit["bundle"], kit["keys"],
         kit["tmp"] / name, version=version)
    return kit["tmp"] / name


@pytest.mark.parametrize("folder", ["rejected", "archive"])
@pytest.mark.parametrize("how", ["link", "file"])
def test_a_reserved_folder_replaced_while_running_never_takes_entries_out(kit, folder, how):
    runtime, watcher = make_watcher(kit)
    ex, outside = kit["exchange"], kit["tmp"] / "outside"
    outside.mkdir()
    os.rename(ex / folder, kit["tmp"] / f"old-{folder}")
    if how == "link":
        os.symlink(outside, ex / folder)
    else:
        (ex / folder).write_bytes(b"not a folder")
    (ex / "junk").write_bytes(b"x")  # refused: goes to rejected/
    drop(_good(kit, "p2", 2), ex)  # accepted: goes to archive/
    watcher.between_cycles()
    outbox = kit["tmp"] / "outbox"
    assert list(outside.iterdir()) == []  # nothing moved through the link
    refused = [e for e in events(outbox, "update_error") if e["detail"]["status"] == "refused"]
    assert len(refused) == 1 and f"{folder}: replaced by" in refused[0]["detail"]["reason"]
    assert (ex / folder).is_dir() and not (ex / folder).is_symlink()
    watcher.between_cycles()  # the displaced link or file is refused as an entry in its turn
    left = sorted(p.name for p in ex.iterdir())
    assert left == [".state", "archive", "rejected"], left
    assert [e["detail"]["version"] for e in events(outbox, "update_accepted")] == [2]
    assert list(outside.iterdir()) == []


def test_a_folder_replaced_while_the_watcher_was_down_is_set_aside_at_start(kit):
    runtime, watcher = make_watcher(kit)
    ex, outside = kit["exchange"], kit["tmp"] / "outside"
    outside.mkdir()
    os.rename(ex / "rejected", kit["tmp"] / "old")
    os.symlink(outside, ex / "rejected")
    runtime, watcher = make_watcher(kit)  # the restart still attaches the updates
    (ex / "junk").write_bytes(b"x")
    drop(_good(kit, "p2", 2), ex)
    watcher.between_cycles()
    watcher.between_cycles()
    outbox = kit["tmp"] / "outbox"
    refused = [e for e in events(outbox, "update_error") if e["detail"]["status"] == "refused"]
    assert len(refused) == 1 and "rejected: replaced by a symbolic link" in \
        refused[0]["detail"]["reason"]
    assert [e["detail"]["version"] for e in events(outbox, "update_accepted")] == [2]
    assert list(outside.iterdir()) == []
    assert sorted(p.name for p in ex.iterdir()) == [".state", "archive", "rejected"]


def test_a_folder_swapped_for_a_link_between_check_and_move_is_refused(kit, monkeypatch):
    runtime, watcher = make_watcher(kit)
    ex, outside = kit["exchange"], kit["tmp"] / "outside"
    outside.mkdir()
    monkeypatch.setattr(watcher.intake, "_check_reserved", lambda found: [])  # lose the race
    os.rename(ex / "rejected", kit["tmp"] / "old")
    os.symlink(outside, ex / "rejected")
    (ex / "junk").write_bytes(b"x")
    watcher.between_cycles()
    rej = events(kit["tmp"] / "outbox", "update_rejected")
    assert len(rej) == 1 and rej[0]["detail"]["moved_to"] is None
    assert "not a real directory" in rej[0]["detail"]["reason"]
    assert list(outside.iterdir()) == [] and (ex / "junk").exists()
    watcher.between_cycles()
    assert len(events(kit["tmp"] / "outbox", "update_rejected")) == 1  # told once


def test_the_state_folder_replaced_by_a_link_is_refused_and_reported_sparingly(kit):
    runtime, watcher = make_watcher(kit)
    ex = kit["exchange"]
    stolen = kit["tmp"] / "stolen-state"
    os.rename(ex / ".state", stolen)
    os.symlink(stolen, ex / ".state")
    drop(_good(kit, "p2", 2), ex)
    for i in range(20):
        (ex / f"j{i}").write_bytes(b"x")  # something to scan each time
        watcher.between_cycles()
        runtime.cycle(record(0.0))
    errs = events(kit["tmp"] / "outbox", "update_error")
    assert errs and "replaced since start-up" in errs[0]["detail"]["reason"]
    assert [e["detail"]["count"] for e in errs] == [1, 2, 4, 8, 16]  # not 20 events
    assert not events(kit["tmp"] / "outbox", "update_accepted") and (ex / "p2").exists()


@settings(max_examples=12, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_a_file_altered_after_signing_but_of_the_same_size_is_refused_at_once(kit, data):
    runtime, watcher = make_watcher(kit)
    version = data.draw(st.integers(2, 10**6))
    upd = kit["tmp"] / f"p{version}"
    if not upd.exists():
        _good(kit, upd.name, version)
    name = data.draw(st.sampled_from(["policy.npz", "policy.json"]))
    d = drop(upd, kit["exchange"], name=f"e{version}-{data.draw(st.integers(0, 10**9))}")
    body = bytearray((d / name).read_bytes())
    at = data.draw(st.integers(0, len(body) - 1))
    body[at] ^= data.draw(st.integers(1, 255))
    st_before = os.stat(d / name)
    (d / name).write_bytes(bytes(body))
    os.utime(d / name, ns=(st_before.st_atime_ns, st_before.st_mtime_ns))  # same mtime too
    before = len(events(kit["tmp"] / "outbox", "update_rejected"))
    watcher.between_cycles()  # one scan: no waiting
    rej = events(kit["tmp"] / "outbox", "update_rejected")[before:]
    assert len(rej) == 1 and "altered after signing" in rej[0]["detail"]["reason"]
    assert name in rej[0]["detail"]["reason"] and not d.exists()
    assert watcher.state.last_version("policy") < version  # not consumed: may be sent again


def test_a_full_state_directory_refuses_the_update_with_an_event_and_goes_on(kit, monkeypatch):
    import flight_bundle.updates.intake as intake_module

    runtime, watcher = make_watcher(kit)
    real = intake_module.write_durable

    def full(path, data):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(intake_module, "write_durable", full)
    drop(_good(kit, "p2", 2), kit["exchange"])
    watcher.between_cycles()
    rej = events(kit["tmp"] / "outbox", "update_rejected")
    assert len(rej) == 1 and "No space left on device" in rej[0]["detail"]["reason"]
    assert "not consumed" in rej[0]["detail"]["reason"]
    assert runtime.cycle(record(0.0)).decision["action"] is not None
    monkeypatch.setattr(intake_module, "write_durable", real)
    drop(_good(kit, "p2b", 2), kit["exchange"], name="p2-again")  # the same version, resent
    watcher.between_cycles()
    assert [e["detail"]["version"] for e in events(kit["tmp"] / "outbox",
                                                    "update_accepted")] == [2]


def test_a_read_only_exchange_refuses_moves_with_an_event_and_goes_on(kit, monkeypatch):
    runtime, watcher = make_watcher(kit)
    real = os.rename

    exchange = str(kit["exchange"].resolve())

    def read_only(src, dst, *, src_dir_fd=None, dst_dir_fd=None):
        where = os.readlink(f"/proc/self/fd/{src_dir_fd}") if src_dir_fd is not None else ""
        if where != exchange:  # the state directory (its own descriptors) stays writable
            return real(src, dst, src_dir_fd=src_dir_fd, dst_dir_fd=dst_dir_fd)
        raise OSError(errno.EROFS, os.strerror(errno.EROFS))

    monkeypatch.setattr(os, "rename", read_only)
    (kit["exchange"] / "junk").write_bytes(b"x")
    drop(_good(kit, "p2", 2), kit["exchange"])
    watcher.between_cycles()
    outbox = kit["tmp"] / "outbox"
    rej = events(outbox, "update_rejected")
    assert len(rej) == 1 and "Read-only file system" in rej[0]["detail"]["reason"]
    acc = events(outbox, "update_accepted")
    assert len(acc) == 1 and acc[0]["detail"]["moved_to"] is None
    assert "Read-only file system" in acc[0]["detail"]["move_error"]
    watcher.between_cycles()
    assert len(events(outbox, "update_rejected")) == 1 and len(events(outbox,
                                                                      "update_accepted")) == 1
    monkeypatch.setattr(os, "rename", real)
    assert runtime.cycle(record(0.0)).decision["action"] is not None
    # writable again, and a restart: the accepted copy left behind is archived, not "replay"
    runtime, watcher = make_watcher(kit)
    watcher.between_cycles()
    left = events(outbox, "update_leftover")
    assert len(left) == 1 and left[0]["detail"]["moved_to"].startswith("archive/")
    assert "was accepted and acknowledged before" in left[0]["detail"]["reason"]
    assert len(events(outbox, "update_accepted")) == 1
    # the junk could not be moved before, so this run refuses (and now moves) it once more
    assert [e["detail"]["update"] for e in events(outbox, "update_rejected")] == ["junk"] * 2
    assert sorted(p.name for p in kit["exchange"].iterdir()) == [".state", "archive",
                                                                  "rejected"]


def test_an_outbox_that_refuses_the_acknowledgement_keeps_it_until_it_is_sent(kit):
    runtime, watcher = make_watcher(kit)
    sink = runtime.sink
    real = sink.event
    failing = {"on": True}

    def event(record):
        if failing["on"] and record["kind"].startswith("update_"):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        real(record)

    sink.event = event
    drop(_good(kit, "p2", 2), kit["exchange"])
    watcher.between_cycles()
    watcher.between_cycles()
    assert not events(kit["tmp"] / "outbox", "update_accepted")
    assert watcher.state.pending and runtime.stats.sink_errors >= 2
    failing["on"] = False
    watcher.between_cycles()
    acc = events(kit["tmp"] / "outbox", "update_accepted")
    assert [e["detail"]["version"] for e in acc] == [2] and not watcher.state.pending
    assert acc[0]["detail"]["moved_to"].startswith("archive/")


@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(manifest=st.one_of(
    st.binary(max_size=512),
    st.recursive(st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
                 lambda kids: st.lists(kids, max_size=4) | st.dictionaries(
                     st.text(max_size=8), kids, max_size=4), max_leaves=20).map(
        lambda v: __import__("json").dumps(v).encode()),
    st.integers(1, 100_000).map(lambda depth: b"[" * depth + b"]" * depth),
    st.integers(300, 5000).map(lambda digits: b'{"version": 1' + b"0" * digits + b"}"),
))
def test_any_manifest_bytes_end_in_a_refusal_never_an_error(kit, manifest):
    import time

    runtime, watcher = make_watcher(kit)
    d = kit["exchange"] / f"m{time.monotonic_ns()}"
    d.mkdir()
    (d / "policy.npz").write_bytes(b"x")
    (d / "update.json").write_bytes(manifest[:60_000])
    watcher.intake.clock = lambda: 0.0
    watcher.between_cycles()
    watcher.intake.clock = lambda: 1e9  # past settle_s: a wait ends in a refusal
    watcher._last_scan = -float("inf")
    watcher.between_cycles()
    outbox = kit["tmp"] / "outbox"
    assert not events(outbox, "update_error"), events(outbox, "update_error")
    assert not d.exists()
    assert runtime.cycle(record(0.0)).decision["action"] is not None


@pytest.mark.parametrize("case", ["accept", "reject"])
def test_a_state_commit_that_fails_changes_nothing_and_the_update_can_be_resent(kit, monkeypatch,
                                                                                case):
    import flight_bundle.updates.store as store_module

    runtime, watcher = make_watcher(kit)
    for t in range(3):
        runtime.cycle(record(float(t)))
    before = watcher.state.model_dump()
    npz, meta = policy_files(kit["mission"], seed=2, corrupt=case == "reject")
    make("policy", {"policy.npz": npz, "policy.json": meta}, kit["bundle"], kit["keys"],
         kit["tmp"] / "p2", version=2, check=False)
    real = store_module.replace_at

    def full(*_args):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(store_module, "replace_at", full)
    drop(kit["tmp"] / "p2", kit["exchange"])
    watcher.between_cycles()
    outbox = kit["tmp"] / "outbox"
    rej = events(outbox, "update_rejected")
    assert len(rej) == 1 and "cannot commit the update state" in rej[0]["detail"]["reason"]
    assert "No space left on device" in rej[0]["detail"]["reason"]
    assert "not consumed" in rej[0]["detail"]["reason"]
    assert watcher.state.model_dump() == before  # nothing changed in memory either
    assert runtime.parts.policy is runtime.bundle.policy
    assert not events(outbox, "update_accepted")
    monkeypatch.setattr(store_module, "replace_at", real)
    drop(kit["tmp"] / "p2", kit["exchange"], name="p2-resent")
    watcher.between_cycles()
    done = events(outbox, "update_accepted" if case == "accept" else "update_rejected")
    assert [e["detail"]["version"] for e in done][-1] == 2
    assert watcher.state.last_version("policy") == 2


def test_a_state_directory_failing_during_a_trial_never_breaks_a_cycle(kit, monkeypatch):
    import flight_bundle.updates.store as store_module

    runtime, watcher = make_watcher(kit)
    drop(_good(kit, "p2", 2), kit["exchange"])
    watcher.between_cycles()
    assert watcher.state.trial is not None

    def full(*_args):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(store_module, "replace_at", full)
    for t in range(5):  # the confirmation's commit fails: an event, the cycles go on
        assert runtime.cycle(record(float(t))).decision["action"] is not None
    errs = events(kit["tmp"] / "outbox", "update_error")
    assert errs and "No space left on device" in errs[0]["detail"]["reason"]


def test_an_exchange_that_cannot_be_used_at_start_leaves_serve_running(kit, monkeypatch):
    from flight_bundle.bundle import load_bundle
    from flight_bundle.runtime import Runtime
    from flight_bundle.serve import _attach_updates
    from flight_bundle.sink import JsonLinesSink
    from flight_bundle.updates import watcher as watcher_module

    def read_only(*a, **k):
        raise PermissionError(errno.EROFS, os.strerror(errno.EROFS))

    monkeypatch.setattr(watcher_module.UpdateWatcher, "restore", read_only)
    runtime = Runtime(load_bundle(kit["bundle"]), JsonLinesSink(kit["tmp"] / "outbox"))
    _attach_updates(runtime, kit["exchange"])
    ev = events(kit["tmp"] / "outbox", "updates")
    assert ev and "cannot start (PermissionError" in ev[0]["detail"]["error"]
    assert runtime.cycle(record(0.0)).decision["action"] is not None
