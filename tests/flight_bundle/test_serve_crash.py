"""The real ``flight-bundle serve`` killed: SIGTERM flushes the open window, kill -9 loses nothing
of it (the write-ahead), and the ground reports the not-yet-sent rows as cause crash."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import time

import pytest

from flight_bundle.downlink.journal import JOURNAL_FILE, read_journal
from pipeline.downlink.decode import decode
from tests.flight_bundle.test_translator import good_record

M = 40  # records in one pass window (lime: 6 h windows, 300 s apart)


def _start(archive, outbox):
    proc = subprocess.Popen(
        [sys.executable, "-m", "flight_bundle.onboard_cli", "serve", str(archive),
         "--telemetry", "udp:0", "--outbox", str(outbox), "--announce"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    line = proc.stderr.readline()
    assert line.startswith("ready udp:"), line
    return proc, int(line.split(":")[1])


def _send(port, n, t0=0.0):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for i in range(n):
            rec = good_record()
            rec["TIME_S"] = t0 + 300.0 * i
            s.sendto(json.dumps(rec).encode(), ("127.0.0.1", port))
            time.sleep(0.002)


def _wait_rows(outbox, n, timeout=10.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        rec = read_journal(outbox / JOURNAL_FILE)
        if rec is not None and len(rec.rows) >= n:
            return
        time.sleep(0.05)
    raise AssertionError(f"serve queued {0 if rec is None else len(rec.rows)} of {n} rows")


def _stop(proc, sig):
    try:
        proc.send_signal(sig)
        return proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()


@pytest.mark.slow  # two serve start-ups
def test_kill_9_loses_no_row_and_the_ground_reports_the_open_window(built, tmp_path):
    outbox = tmp_path / "out"
    proc, port = _start(built.archive, outbox)
    _send(port, M)
    _wait_rows(outbox, M)
    _stop(proc, signal.SIGKILL)
    assert proc.returncode == -signal.SIGKILL
    d = decode([outbox])
    assert d.decisions.height == 0  # the whole window was open
    assert d.lost_rows() == {"crash": M}, d.losses  # declared worst case: the open window, reported
    # the next start sends it first; a SIGTERM then ends that run cleanly
    proc, port = _start(built.archive, outbox)
    _send(port, 3, t0=300.0 * M)
    time.sleep(0.5)
    _, err = _stop(proc, signal.SIGTERM)
    assert proc.returncode == 0, err
    d = decode([outbox])
    assert d.decisions.height == M + 3 and d.lost_rows() == {}, d.losses
    assert d.decisions["cycle"].is_unique().all()
    assert "downlink_recovered" in d.events["kind"].to_list()
    assert not (outbox / JOURNAL_FILE).exists()


def test_sigterm_flushes_the_open_window(built, tmp_path):
    outbox = tmp_path / "out"
    proc, port = _start(built.archive, outbox)
    _send(port, M)
    _wait_rows(outbox, M)
    _, err = _stop(proc, signal.SIGTERM)
    assert proc.returncode == 0, err
    d = decode([outbox])
    assert d.decisions.height == M and d.lost_rows() == {} and not d.gaps
    assert not (outbox / JOURNAL_FILE).exists()
    # the meta packets lost: the bundle that flew gives the layout; without it, the rows are
    # reported undecodable with their count
    from typer.testing import CliRunner

    from pipeline.cli.app import app

    (layout,) = d.layouts.values()
    bare = tmp_path / "no-meta"
    bare.mkdir()
    for f in outbox.glob("*.pkt"):
        if int(f.name.split("_")[1], 16) != layout.meta_apid:
            (bare / f.name).write_bytes(f.read_bytes())
    run = CliRunner().invoke
    r = run(app, ["downlink", "decode", str(bare), "--out", str(tmp_path / "d.parquet"), "--bundle",
                  str(built.directory)])
    assert r.exit_code == 0, r.output
    assert f"{M} decision rows" in r.output and "rows lost: none counted" in r.output
    r = run(app, ["downlink", "report", str(bare)])
    assert r.exit_code == 0, r.output
    assert "missing layout" in r.output and f"missing layout {M}" in r.output.replace("\n", " ")
