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
    a = approve(d, "alice")
    send(kit, [a])
    clock.t += 1.0
    watcher.between_cycles()
    run_cycles(runtime, 2, t0=10.0, dt=0.5)
    runtime.sink.close()
    events = decode([outbox]).events
    commands = [json.loads(x) for x in events.filter(events["kind"] == "command")["detail"]]
    assert commands == [{"action": d["action"], "action_index": d["action_index"],
                         "approval": a.id, "approved_by": "alice", "cycle": d["cycle"],
                         "decided_s": d["time_s"]}]
