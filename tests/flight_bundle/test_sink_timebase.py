"""The JSON-lines debugging sink has the downlink's one time base: mission time, sender's clock aside."""

from __future__ import annotations

import json

from flight_bundle.serve import serve
from flight_bundle.sink import JsonLinesSink
from tests.flight_bundle.test_serve import read_jsonl, write_replay


def test_events_carry_mission_time_and_the_senders_clock_apart(tmp_path):
    sink = JsonLinesSink(tmp_path)
    sink.event({"time_s": 1.7e9, "kind": "start", "detail": {}})  # before any decision
    sink.decision({"time_s": 1200.0, "cycle": 0})
    sink.event({"time_s": 1.7e9 + 3, "kind": "health", "detail": {"n": 1}})
    sink.decision({"time_s": float("nan"), "cycle": 1})  # no mission time: the last one holds
    sink.event({"time_s": None, "kind": "stop", "detail": {}})
    sink.close()
    events = read_jsonl(tmp_path / "events.jsonl")
    assert [(e["kind"], e["time_s"], e["clock_s"]) for e in events] == [
        ("start", None, 1.7e9), ("health", 1200.0, 1.7e9 + 3), ("stop", 1200.0, None)]
    assert events[1]["detail"] == {"n": 1}


def test_a_served_replay_writes_no_wall_clock_time(built, tmp_path):
    replay = write_replay(tmp_path / "t.jsonl")
    serve(built.directory, str(replay), tmp_path / "out", install_signals=False,
          sink=JsonLinesSink(tmp_path / "out"))
    decisions = read_jsonl(tmp_path / "out" / "decisions.jsonl")
    times = {d["time_s"] for d in decisions}
    events = read_jsonl(tmp_path / "out" / "events.jsonl")
    assert events and all(e["time_s"] is None or e["time_s"] in times for e in events), json.dumps(events)[:400]
    assert any(isinstance(e["clock_s"], float) and e["clock_s"] > 1e9 for e in events)  # the host's clock
