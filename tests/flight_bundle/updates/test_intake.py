"""The intake: half-copied updates are waited for, hostile entries refused with their reason."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import pytest

from tests.flight_bundle.updates.kit import (
    FAST,
    drop,
    events,
    make,
    make_watcher,
    policy_files,
)


def test_manifest_refuses_path_traversal_names():
    from schemas.update import UpdateFile

    with pytest.raises(ValueError, match="not a plain name"):
        UpdateFile(name="../../etc/passwd", size=1, sha256="0" * 64)


def test_half_copied_update_is_waited_for_then_accepted(kit):
    runtime, watcher = make_watcher(kit)
    npz, meta = policy_files(kit["mission"], seed=2)
    make("policy", {"policy.npz": npz, "policy.json": meta}, kit["bundle"], kit["keys"],
         kit["tmp"] / "p2", version=2)
    dest = kit["exchange"] / "p2"
    dest.mkdir()
    (dest / "update.json").write_bytes((kit["tmp"] / "p2" / "update.json").read_bytes())
    (dest / "policy.json").write_bytes(meta)
    (dest / "policy.npz").write_bytes(npz[: len(npz) // 2])  # half copied
    watcher.between_cycles()
    assert dest.exists() and not events(kit["tmp"] / "outbox", "update_accepted")
    with (dest / "policy.npz").open("ab") as fh:
        fh.write(npz[len(npz) // 2:])
    watcher.between_cycles()
    acc = events(kit["tmp"] / "outbox", "update_accepted")
    assert [e["detail"]["version"] for e in acc] == [2]
    assert runtime.parts.version.endswith("policy-2")
    assert not dest.exists() and len(list((kit["exchange"] / "archive").iterdir())) == 2


@pytest.mark.parametrize("case", ["symlink_entry", "symlink_child", "hardlink", "oversize",
                                  "plain_file", "other_mission", "forged", "hooks_off",
                                  "unlisted"])
def test_hostile_entries_are_rejected_with_their_reason(kit, case):
    runtime, watcher = make_watcher(kit)
    ex, tmp = kit["exchange"], kit["tmp"]
    npz, meta = policy_files(kit["mission"], seed=3)
    good = tmp / "good"
    make("policy", {"policy.npz": npz, "policy.json": meta}, kit["bundle"], kit["keys"], good,
         version=3)
    expect = {
        "symlink_entry": "symbolic link", "symlink_child": "symbolic link",
        "hardlink": "hard link", "oversize": "larger than", "plain_file": "plain file",
        "other_mission": "mission", "forged": "does not verify", "hooks_off": "hooks are disabled",
        "unlisted": "not listed",
    }[case]
    if case == "symlink_entry":
        os.symlink("/etc", ex / "evil")
    elif case == "symlink_child":
        d = drop(good, ex)
        (d / "policy.npz").unlink()
        os.symlink("/etc/passwd", d / "policy.npz")
    elif case == "hardlink":
        d = drop(good, ex)
        outside = tmp / "outside.bin"
        outside.write_bytes(npz)
        (d / "policy.npz").unlink()
        os.link(outside, d / "policy.npz")
    elif case == "oversize":
        d = ex / "big"
        d.mkdir()
        with (d / "policy.npz").open("wb") as fh:
            fh.truncate(FAST.max_file_bytes + 1)
    elif case == "plain_file":
        (ex / "policy.npz").write_bytes(npz)
    elif case == "other_mission":
        d = drop(good, ex)
        data = json.loads((d / "update.json").read_text())
        data["mission"] = "sixu"
        (d / "update.json").write_text(json.dumps(data))
    elif case == "forged":
        d = drop(good, ex)
        data = json.loads((d / "update.json").read_text())
        data["version"] = 99
        (d / "update.json").write_text(json.dumps(data))
    elif case == "hooks_off":
        make("hook", {"hook.py": b"print('hi')\n"}, kit["bundle"], kit["keys"], tmp / "h",
             version=1)
        drop(tmp / "h", ex)
    elif case == "unlisted":
        d = drop(good, ex)
        (d / "extra.bin").write_bytes(b"x")
        watcher.between_cycles()
        time.sleep(FAST.settle_s + 0.05)
        watcher.intake.clock = time.monotonic
    watcher.intake.clock = time.monotonic
    watcher.between_cycles()
    if case == "unlisted":
        time.sleep(FAST.settle_s + 0.05)
        watcher.between_cycles()
    rej = events(tmp / "outbox", "update_rejected")
    assert len(rej) == 1, rej
    assert expect in rej[0]["detail"]["reason"]
    assert rej[0]["detail"]["moved_to"].startswith("rejected/")
    assert [p.name for p in ex.iterdir() if p.name not in {"archive", "rejected", ".state"}] == []
    assert runtime.parts.version == runtime.bundle.manifest.bundle_version  # nothing swapped
    if case == "symlink_child":
        assert Path("/etc/passwd").exists()  # the link was moved, not its target


def test_replayed_version_is_rejected_after_acceptance(kit):
    runtime, watcher = make_watcher(kit)
    npz, meta = policy_files(kit["mission"], seed=4)
    make("policy", {"policy.npz": npz, "policy.json": meta}, kit["bundle"], kit["keys"],
         kit["tmp"] / "p4", version=4)
    drop(kit["tmp"] / "p4", kit["exchange"])
    watcher.between_cycles()
    drop(kit["tmp"] / "p4", kit["exchange"], name="p4-again")
    watcher.between_cycles()
    rej = events(kit["tmp"] / "outbox", "update_rejected")
    assert len(rej) == 1 and "not above the last policy version 4" in rej[0]["detail"]["reason"]


def test_flood_is_refused_beyond_the_entry_limit(kit):
    runtime, watcher = make_watcher(kit)
    for i in range(FAST.max_entries + 12):
        (kit["exchange"] / f"junk{i:03d}").write_bytes(b"x")
    watcher.between_cycles()
    rej = events(kit["tmp"] / "outbox", "update_rejected")
    flood = events(kit["tmp"] / "outbox", "update_flood")
    assert len(rej) == FAST.max_events_per_scan
    assert flood and flood[0]["detail"]["count"] == FAST.max_entries + 12 - FAST.max_events_per_scan
    assert len(list((kit["exchange"] / "rejected").glob("*.reason"))) == FAST.max_entries + 12
