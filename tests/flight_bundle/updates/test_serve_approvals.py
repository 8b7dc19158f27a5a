"""An approval file dropped into a running ``flight-bundle serve``: the command comes back.

The end-to-end path: the decision downlinked, an operator's signed approval of it copied into
the exchange directory, the command event in the outbox naming who approved, and the command
datagram sent back to the bus computer.
"""

from __future__ import annotations

import json
import time

import pytest

from schemas.update import UpdateLimits
from tests.flight_bundle.updates.approval_kit import approval_kit, approve, operator_key
from tests.flight_bundle.updates.kit import drop, record
from tests.flight_bundle.updates.test_serve_updates import Serve

LIMITS = UpdateLimits(poll_interval_s=0.05, settle_s=0.3, health_cycles=3, dry_run_samples=64)


@pytest.mark.slow
def test_serve_commands_an_approved_recommendation(tmp_path, lime):
    from pipeline.ops.approvals import make_approvals

    kit = approval_kit(tmp_path, lime, limits=LIMITS)
    s = Serve(kit["bundle"], kit["exchange"], tmp_path / "outbox")
    t = [0.0]

    def pump(n=1):  # records 0.1 s apart: the recommendation stands while the file travels
        for _ in range(n):
            t[0] += 0.1
            s.sock.sendto(json.dumps(record(t[0])).encode(), ("127.0.0.1", s.port))
            time.sleep(0.02)

    try:
        pump(3)
        s.wait_for(lambda: len(s.decisions()) >= 3, "three decisions")
        d = s.decisions()[-1]
        assert d["approval"] == "pending"
        a = approve(d, "bob")
        make_approvals(kit["bundle"], [a], operator_key(kit, "bob"), tmp_path / "up" / "pass-7")
        drop(tmp_path / "up" / "pass-7", kit["exchange"])

        def commanded():
            pump()
            return [e for e in s.events("command") if e["detail"].get("approved_by")]

        [cmd] = s.wait_for(commanded, "the approved command")
        assert cmd["detail"]["approval"] == a.id and cmd["detail"]["approved_by"] == "bob"
        assert cmd["detail"]["cycle"] == d["cycle"] and cmd["detail"]["action"] == d["action"]
        [ack] = s.wait_for(lambda: s.events("update_accepted"), "acknowledgement")
        assert ack["detail"]["kind"] == "approval" and ack["detail"]["approved"] == 1
        s.sock.settimeout(5.0)
        while True:  # the bus computer hears the command on the socket it sends from
            try:
                sent = json.loads(s.sock.recv(65536))
            except TimeoutError:
                pytest.fail("no command datagram came back to the sender")
            if sent["kind"] == "command":
                break
        assert sent["detail"]["approved_by"] == "bob" and sent["detail"]["approval"] == a.id
    finally:
        assert s.stop() == 0


def test_the_approved_command_is_downlinked_in_packets(tmp_path, lime):
    from flight_bundle.bundle import load_bundle
    from flight_bundle.downlink import sink_for_bundle
    from flight_bundle.runtime import Runtime
    from flight_bundle.updates.watcher import UpdateWatcher
    from pipeline.downlink.decode import decode
    from tests.flight_bundle.updates.approval_kit import run_cycles, send
    from tests.flight_bundle.updates.kit import Clock

    kit = approval_kit(tmp_path, lime)
    bundle = load_bundle(kit["bundle"])
    outbox = tmp_path / "packets"
    runtime = Runtime(bundle, sink_for_bundle(bundle, outbox, fsync=False))
    clock = Clock()
    watcher = UpdateWatcher(runtime, kit["exchange"], clock=clock)
    watcher.restore()
    d = run_cycles(runtime, 3, dt=0.5)[-1]
    runtime.sink.flush()  # a window goes down; the operator approves from the decoded row
    rows = decode([outbox]).decisions
    row = rows.filter(rows["cycle"] == d["cycle"]).to_dicts()[0]
    assert row["time [s]"] == pytest.approx(d["time_s"], abs=5e-4)  # sent in 1 ms steps
    a = approve(row, "alice")
    send(kit, [a])
    clock.t += 1.0
    watcher.between_cycles()
    run_cycles(runtime, 2, t0=10.0, dt=0.5)
    runtime.sink.close()
    events = decode([outbox]).events
    commands = [json.loads(x) for x in events.filter(events["kind"] == "command")["detail"]]
    assert commands == [{"action": d["action"], "action_index": d["action_index"],
                         "approval": a.id, "approved_by": "alice", "cycle": d["cycle"],
                         "decided_s": row["time [s]"]}]


@pytest.mark.slow
def test_kill_after_committing_approvals_commands_at_most_once(tmp_path, lime):
    """Killed between the commit of an approval file and its command events: after the
    restart the acknowledgement is sent once, no command is ever sent, and the same file
    dropped again is refused as a replay."""
    import signal

    from pipeline.ops.approvals import make_approvals

    kit = approval_kit(tmp_path, lime, limits=LIMITS)
    outbox = tmp_path / "outbox"
    s = Serve(kit["bundle"], kit["exchange"], outbox,
              env={"FLIGHT_BUNDLE_UPDATE_FAULT": "approve"})
    t = [0.0]

    def pump(server):
        t[0] += 0.1
        server.sock.sendto(json.dumps(record(t[0])).encode(), ("127.0.0.1", server.port))
        time.sleep(0.02)

    for _ in range(3):
        pump(s)
    s.wait_for(lambda: len(s.decisions()) >= 3, "three decisions")
    up = tmp_path / "up" / "pass-1"
    make_approvals(kit["bundle"], [approve(s.decisions()[-1])], operator_key(kit, "alice"), up)
    drop(up, kit["exchange"])
    end = time.monotonic() + 20
    while s.proc.poll() is None and time.monotonic() < end:
        pump(s)
    assert s.proc.wait(timeout=5) == -signal.SIGKILL
    s.sock.close()
    s = Serve(kit["bundle"], kit["exchange"], outbox)
    try:
        [ack] = s.wait_for(lambda: s.events("update_accepted"), "the acknowledgement")
        assert ack["detail"]["kind"] == "approval" and ack["detail"]["approved"] == 1
        drop(up, kit["exchange"], name="pass-1-again")
        s.wait_for(lambda: pump(s) or s.events("update_rejected"), "the replay's refusal")
    finally:
        assert s.stop() == 0
    assert "processed before" in s.events("update_rejected")[0]["detail"]["reason"]
    assert len(s.events("update_accepted")) == 1
    assert not s.events("command")  # lost with the kill, never repeated
