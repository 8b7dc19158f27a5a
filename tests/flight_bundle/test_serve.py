"""The serve loop: replay file, localhost UDP and TCP, bad records, authority, SIGTERM."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest

from flight_bundle import load_bundle
from flight_bundle.recommend import DECISION_KEYS
from flight_bundle.serve import parse_source, serve
from flight_bundle.sink import JsonLinesSink, open_sink
from schemas.bundle import AuthoritySettings
from schemas.errors import BundleError, TelemetryError
from tests.flight_bundle.conftest import build_bundle
from tests.flight_bundle.test_translator import good_record


def read_jsonl(path):
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def write_replay(path, n=12):
    lines = []
    for i in range(n):
        rec = good_record()
        rec["TIME_S"] = 300.0 * i
        rec["RW1_SPEED"] = 500.0 * (i % 10)
        lines.append(json.dumps(rec))
    lines[3] = "this is not json"
    if n > 5:
        bad = good_record()
        bad["TIME_S"] = 1500.0
        del bad["EPS_BATT_V"]
        lines[5] = json.dumps(bad)
    path.write_text("\n".join(lines) + "\n")
    return path


def test_replay_file_every_cycle_recorded_bad_records_do_not_stop(built, tmp_path):
    replay = write_replay(tmp_path / "t.jsonl")
    rt = serve(built.directory, str(replay), tmp_path / "out", install_signals=False,
               sink=JsonLinesSink(tmp_path / "out"))
    decisions = read_jsonl(tmp_path / "out" / "decisions.jsonl")
    events = read_jsonl(tmp_path / "out" / "events.jsonl")
    assert len(decisions) == 12 and rt.stats.refused == 2
    assert all(tuple(d) == DECISION_KEYS for d in decisions)
    ok = decisions[0]
    assert ok["action"] in ("drift", "charge", "desaturate")
    assert ok["authority"] == "recommend" and ok["approval"] == "pending"
    assert sum(ok["probs"].values()) == pytest.approx(1.0)
    assert ok["telemetry"]["RW1_SPEED"] == 0.0 and "battery_charge_fraction" in ok["observation"]
    assert decisions[3]["action"] is None and decisions[3]["approval"] == "none"
    assert "not a JSON record" in decisions[3]["problems"][0]
    assert "'EPS_BATT_V'" in decisions[5]["problems"][0] and decisions[5]["time_s"] == 1500.0
    kinds = [e["kind"] for e in events]
    assert kinds[0] == "start" and kinds[-1] == "stop" and "command" not in kinds
    assert kinds.count("health") >= 2  # every 5 cycles, and at shutdown
    health = [e for e in events if e["kind"] == "health"][0]["detail"]
    assert health["cycles"] == 5 and health["median_cycle_us"] > 0


def test_autonomous_action_emits_a_command(tmp_path, lime):
    auth = AuthoritySettings(default="autonomous")
    b = build_bundle(tmp_path, lime, authority=auth)
    replay = write_replay(tmp_path / "t.jsonl", n=4)
    rt = serve(b.directory, str(replay), tmp_path / "out", install_signals=False,
               sink=JsonLinesSink(tmp_path / "out"))
    decisions = read_jsonl(tmp_path / "out" / "decisions.jsonl")
    commands = [e for e in read_jsonl(tmp_path / "out" / "events.jsonl") if e["kind"] == "command"]
    assert rt.stats.commands == 3 == len(commands)  # record 3 is not JSON: no command
    assert decisions[0]["approval"] == "autonomous"
    assert commands[0]["detail"]["action"] == decisions[0]["action"]


def _serve_thread(bundle, source, out, **kw):
    ready = threading.Event()
    port = {}

    def on_ready(p):
        port["p"] = p
        ready.set()

    box = {}
    th = threading.Thread(
        target=lambda: box.setdefault("rt", serve(bundle, source, out, install_signals=False,
                                                  on_ready=on_ready, **kw)),
        daemon=True,
    )
    th.start()
    assert ready.wait(10)
    return th, port["p"], box


def free_port(kind=socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_udp_source_replies_with_commands(tmp_path, lime):
    b = build_bundle(tmp_path, lime, authority=AuthoritySettings(default="autonomous"))
    port = free_port()
    th, port, box = _serve_thread(b.directory, f"udp:{port}", tmp_path / "out", max_cycles=3)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.settimeout(5)
        s.sendto(json.dumps(good_record()).encode(), ("127.0.0.1", port))
        reply = json.loads(s.recvfrom(65536)[0])
        s.sendto(b"\xff garbage", ("127.0.0.1", port))
        s.sendto(json.dumps(good_record()).encode(), ("127.0.0.1", port))
        reply2 = json.loads(s.recvfrom(65536)[0])
    th.join(10)
    assert reply["kind"] == "command" and reply["detail"]["cycle"] == 0
    assert reply2["detail"]["cycle"] == 2
    assert box["rt"].stats.cycles == 3 and box["rt"].stats.refused == 1


def test_tcp_source_reads_lines(built, tmp_path):
    port = free_port(socket.SOCK_STREAM)
    th, port, box = _serve_thread(built.directory, f"tcp:{port}", tmp_path / "out", max_cycles=3,
                                  sink=JsonLinesSink(tmp_path / "out"))
    with socket.create_connection(("127.0.0.1", port), timeout=5) as s:
        payload = (json.dumps(good_record()) + "\n") * 2 + "[1, 2]\n"
        s.sendall(payload[:50].encode())  # a record split across two segments
        time.sleep(0.05)
        s.sendall(payload[50:].encode())
        th.join(10)
    decisions = read_jsonl(tmp_path / "out" / "decisions.jsonl")
    assert [d["action"] is None for d in decisions] == [False, False, True]
    assert "never by position" in decisions[2]["problems"][0]


def test_sources_must_be_localhost_or_a_file(tmp_path):
    assert parse_source("udp:5005").port == 5005
    assert parse_source("tcp://localhost:7000").kind == "tcp"
    with pytest.raises(TelemetryError, match="on localhost"):
        parse_source("udp:10.0.0.5:5005")
    with pytest.raises(TelemetryError, match="no such telemetry file"):
        parse_source(str(tmp_path / "none.csv"))


def test_all_interfaces_only_when_asked():
    assert parse_source("udp:5005").host == "127.0.0.1"
    explicit = parse_source("udp:0.0.0.0:5005")  # a container with a published port
    assert (explicit.kind, explicit.host, explicit.port) == ("udp", "0.0.0.0", 5005)
    assert str(explicit) == "udp:0.0.0.0:5005"


def test_heartbeat_feeds_the_health_check(built, tmp_path):
    from flight_bundle.onboard_cli import main
    from flight_bundle.serve import check_heartbeat

    beat = tmp_path / "state" / "hb.json"
    with pytest.raises(TelemetryError, match="no readable heartbeat"):
        check_heartbeat(beat, 300)
    replay = write_replay(tmp_path / "t.jsonl")
    serve(built.directory, str(replay), tmp_path / "out", install_signals=False,
          sink=JsonLinesSink(tmp_path / "out"), heartbeat=beat)
    assert "healthy: heartbeat 0 s ago" in check_heartbeat(beat, 300)
    assert main(["health", "--heartbeat", str(beat), "--max-age", "60"]) == 0
    stale = json.loads(beat.read_text())
    stale["time_unix"] -= 1000
    beat.write_text(json.dumps(stale))
    with pytest.raises(TelemetryError, match="last heartbeat 1000 s ago, more than 300 s"):
        check_heartbeat(beat, 300)
    assert main(["health", "--heartbeat", str(beat)]) == 2


def test_sigterm_stops_the_console_script_cleanly(built, tmp_path):
    proc = subprocess.Popen(
        [sys.executable, "-m", "flight_bundle.onboard_cli", "serve", str(built.archive),
         "--telemetry", "udp:0", "--outbox", str(tmp_path / "out"), "--announce"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        line = proc.stderr.readline()
        assert line.startswith("ready udp:"), line
        port = int(line.split(":")[1])
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            s.sendto(json.dumps(good_record()).encode(), ("127.0.0.1", port))
            s.sendto(b"{broken", ("127.0.0.1", port))
        time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["cycles"] == 2 and summary["refused"] == 1
    assert any(ln.startswith("health ") for ln in err.splitlines())  # the shutdown health line
    assert list((tmp_path / "out").iterdir())  # the downlink wrote packets


def test_default_sink_is_the_downlink_encoder(built, tmp_path):
    sink = open_sink(tmp_path / "out", load_bundle(built.directory))
    assert type(sink).__name__ == "Encoder"
    sink.close()


def test_open_sink_gives_json_lines_and_names_the_formats_it_knows(built, tmp_path):
    bundle = load_bundle(built.directory)
    sink = open_sink(tmp_path / "jsonl", bundle, "jsonl")
    assert isinstance(sink, JsonLinesSink)
    sink.close()
    with pytest.raises(BundleError, match=r"outbox format 'csv': expected one of \['ccsds', 'jsonl'\]"):
        open_sink(tmp_path / "csv", bundle, "csv")


def test_operator_console_shows_the_instructions(built, tmp_path, capsys):
    from flight_bundle.onboard_cli import main

    replay = write_replay(tmp_path / "t.jsonl", n=4)
    assert main(["serve", str(built.directory), "--telemetry", str(replay), "--outbox",
                 str(tmp_path / "out"), "--operator"]) == 0
    out = capsys.readouterr().out
    assert "cycle 0 t=0 s: RECOMMEND (approve?)" in out
    bad = [ln for ln in out.splitlines() if ln.startswith("cycle 3 t=")][0]
    assert "NO RECOMMENDATION: " in bad and "not a JSON record" in bad
    b = load_bundle(built.directory)
    first_action = out.splitlines()[0].split("RECOMMEND (approve?) ")[1].split()[0]
    assert all(f"    {step}" in out for step in b.instructions[first_action])
