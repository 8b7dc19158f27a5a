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
