"""The one window of exactly-once acknowledgement, closed on the ground: a real ``flight-bundle
serve`` (CCSDS outbox) killed after the sink took ``update_accepted`` and before the watcher
committed it as sent re-sends it after the restart with the same ``ack`` id, and the ground
decoder keeps one."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time

import pytest

from flight_bundle.downlink.journal import JOURNAL_FILE, read_journal
from pipeline.downlink.decode import decode
from tests.flight_bundle.updates.kit import drop, record
from tests.flight_bundle.updates.test_serve_updates import EXE, _policy, _port, site  # noqa: F401

pytestmark = pytest.mark.slow


STARTED: list[subprocess.Popen] = []


@pytest.fixture(autouse=True)
def _reap():
    """Kill what a failing test left running."""
    yield
    while STARTED:
        p = STARTED.pop()
        if p.poll() is None:
            p.kill()
            p.wait(timeout=10)


class CcsdsServe:
    """``flight-bundle serve`` on UDP with the default (CCSDS) outbox."""

    def __init__(self, bundle, exchange, outbox, env=None):
        self.port, self.outbox, self.t = _port(), outbox, 0.0
        self.proc = subprocess.Popen(
            [str(EXE), "serve", str(bundle), "--telemetry", f"udp:{self.port}", "--exchange",
             str(exchange), "--outbox", str(outbox), "--heartbeat", str(outbox.parent / "beat")],
            env={**os.environ, **(env or {})}, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
        STARTED.append(self.proc)
        import socket

        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)

    def send(self, n=1):
        for _ in range(n):
            self.t += 10.0
            self.sock.sendto(json.dumps(record(self.t)).encode(), ("127.0.0.1", self.port))
            time.sleep(0.02)

    def beating(self) -> bool:
        try:
            return json.loads((self.outbox.parent / "beat").read_text())["pid"] == self.proc.pid
        except (OSError, ValueError, KeyError):
            return False

    def queued(self, kind):
        """Events of ``kind`` in the open window's write-ahead (not yet packets)."""
        journal = read_journal(self.outbox / JOURNAL_FILE)
        return [e for e in (journal.events if journal else []) if e.get("kind") == kind]

    def pump_until(self, cond, what, timeout=30.0):
        end = time.monotonic() + timeout
        while time.monotonic() < end and self.proc.poll() is None:
            if cond():
                return
            self.send()
        if not cond():
            raise AssertionError(f"timed out waiting for {what}: {self.proc.stderr.read()[-2000:]!r}"
                                 if self.proc.poll() is not None else f"timed out waiting for {what}")


def test_an_ack_resent_after_a_kill_is_dropped_by_the_ground(site):  # noqa: F811
    ex, outbox = site["exchange"], site["tmp"] / "outbox"
    s = CcsdsServe(site["bundle"], ex, outbox, env={"FLIGHT_BUNDLE_UPDATE_FAULT": "sent"})
    s.pump_until(s.beating, "the start")
    drop(_policy(site, "p2", 2, seed=2), ex)
    end = time.monotonic() + 30
    while s.proc.poll() is None and time.monotonic() < end:
        s.send()
    assert s.proc.wait(timeout=5) == -signal.SIGKILL  # killed right after the sink took it
    s.sock.close()
    (taken,) = s.queued("update_accepted")
    s = CcsdsServe(site["bundle"], ex, outbox)
    s.t = 1000.0
    # the heartbeat is written by the loop (signal handlers in place, the killed run's window
    # recovered and sent)
    s.pump_until(s.beating, "the restart")
    s.send(3)
    s.proc.send_signal(signal.SIGTERM)
    assert s.proc.wait(timeout=20) == 0
    s.sock.close()
    d = decode([outbox])
    acc = d.events.filter(d.events["kind"] == "update_accepted")
    assert acc.height == 1 and d.repeated_acks == 1, d.events.select("kind", "detail").rows()
    detail = json.loads(acc["detail"][0])
    assert detail["ack"] == taken["detail"]["ack"] and len(detail["ack"]) == 16
    assert detail["version"] == 2 and detail["moved_to"].startswith("archive/")
    assert d.lost_rows() == {} and len(d.run_ids) == 1  # one outbox, one run, nothing lost
