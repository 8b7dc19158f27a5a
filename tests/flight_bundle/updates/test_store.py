"""The persistent state: a damaged commit falls back to the previous one."""

from __future__ import annotations


def test_state_falls_back_to_previous_commit_when_damaged(tmp_path):
    from flight_bundle.updates.store import StateFile, StateStore

    store = StateStore(tmp_path)
    s = StateFile()
    s.note("policy", 3, "p3", "accepted")
    store.commit(s)
    s.note("policy", 4, "p4", "accepted")
    store.commit(s)
    (tmp_path / "state.json").write_text('{"format": 1, "act')  # torn write
    again = StateStore(tmp_path).load()
    assert again.last_version("policy") == 3


def test_folders_replaced_by_links_after_the_check_are_never_written_through(tmp_path):
    """The race the check alone leaves: the state folders swapped for links between the check
    and the use. Every use goes through the descriptors opened at start-up, so the writes land
    in the original folders and nothing reaches the link's target."""
    import os
    from types import SimpleNamespace

    from flight_bundle.updates.store import StateFile, StateStore

    root, outside = tmp_path / "state", tmp_path / "outside"
    outside.mkdir()
    store = StateStore(root)
    store.check = lambda: None  # lose the race: the swap happens after the check
    staged = root / "staging" / "policy-3"
    staged.mkdir()
    (staged / "policy.json").write_text("{}")
    os.rename(root / "slots", tmp_path / "slots.orig")
    os.symlink(outside, root / "slots")
    os.rename(root, tmp_path / "state.orig")
    os.symlink(outside, root)
    s = StateFile()
    s.note("policy", 3, "p3", "accepted")
    store.commit(s)
    ref = store.install_slot(staged, SimpleNamespace(kind="policy", version=3))
    assert (tmp_path / "slots.orig" / "policy-3" / "policy.json").exists() and ref.slot == "policy-3"
    assert list(outside.iterdir()) == []
    store.collect(StateFile())
    assert list(outside.iterdir()) == []
    assert StateFile.model_validate_json((tmp_path / "state.orig" / "state.json").read_text()) \
        .last_version("policy") == 3
    assert not (tmp_path / "slots.orig" / "policy-3").exists()  # collected, in the original
    store.close()


def test_a_state_folder_that_is_a_link_at_start_up_is_refused(tmp_path):
    import os

    import pytest

    from flight_bundle.updates.store import StateStore
    from schemas.errors import UpdateError

    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "state").mkdir()
    os.symlink(tmp_path / "elsewhere", tmp_path / "state" / "slots")
    with pytest.raises(UpdateError, match="not a real directory"):
        StateStore(tmp_path / "state")
    assert list((tmp_path / "elsewhere").iterdir()) == []
