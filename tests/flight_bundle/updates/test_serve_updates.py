"""Drop-in updates against a real running ``flight-bundle serve`` (a subprocess on localhost UDP).

Each scenario ends as the issue says, and the outbox shows the acknowledgement event.
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from schemas.update import UpdateLimits
from tests.flight_bundle.updates.kit import build_bundle, drop, make, policy_files, record

pytestmark = pytest.mark.slow

LIMITS = UpdateLimits(poll_interval_s=0.05, settle_s=0.3, health_cycles=3, dry_run_samples=64)
EXE = Path(sys.executable).with_name("flight-bundle")


def _port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Serve:
    def __init__(self, bundle: Path, exchange: Path, outbox: Path, env: dict | None = None):
        self.port = _port()
        self.outbox = outbox
        started = len(self.events("start"))
        self.proc = subprocess.Popen(
            [str(EXE), "serve", str(bundle), "--telemetry", f"udp:{self.port}", "--exchange",
             str(exchange), "--outbox", str(outbox), "--outbox-format", "jsonl"],
            env={**os.environ, **(env or {})}, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        )
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.t = 0.0
        self.wait_for(lambda: len(self.events("start")) > started, "start event")

    def send(self, n=1, **kw) -> None:
        for _ in range(n):
            self.t += 10.0
            self.sock.sendto(json.dumps(record(self.t, **kw)).encode(), ("127.0.0.1", self.port))
            time.sleep(0.02)

    def events(self, kind=None) -> list[dict]:
        path = self.outbox / "events.jsonl"
        if not path.exists():
            return []
        lines = [json.loads(x) for x in path.read_text().splitlines() if x.strip()]
        return [e for e in lines if kind is None or e["kind"] == kind]

    def decisions(self) -> list[dict]:
        path = self.outbox / "decisions.jsonl"
        return [json.loads(x) for x in path.read_text().splitlines() if x.strip()]

    def wait_for(self, cond, what: str, timeout=20.0, pump=False):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            got = cond()
            if got:
                return got
            if self.proc.poll() is not None:
                break
            if pump:
                self.send()
            time.sleep(0.05)
        err = self.proc.stderr.read().decode() if self.proc.poll() is not None else ""
        raise AssertionError(f"timed out waiting for {what}; events {self.events()}; {err}")

    def stop(self) -> int:
        self.proc.send_signal(signal.SIGTERM)
        rc = self.proc.wait(timeout=20)
        self.sock.close()
        return rc


@pytest.fixture
def site(tmp_path, lime):
    from pipeline.signing import keygen

    keys = tmp_path / "keys"
    keygen(keys)
    bundle = build_bundle(tmp_path, lime, keys, limits=LIMITS)
    exchange = tmp_path / "exchange"
    exchange.mkdir()
    return {"tmp": tmp_path, "keys": keys, "bundle": bundle, "exchange": exchange, "mission": lime}


def _policy(site, name, version, check=True, **kw):
    npz, meta = policy_files(site["mission"], **kw)
    make("policy", {"policy.npz": npz, "policy.json": meta}, site["bundle"], site["keys"],
         site["tmp"] / name, version=version, check=check)
    return site["tmp"] / name


def test_serve_acknowledges_good_corrupt_replayed_hostile_and_unhealthy_updates(site):
    ex = site["exchange"]
    s = Serve(site["bundle"], ex, site["tmp"] / "outbox")
    try:
        s.send(5)
        # good: accepted, then confirmed after the health cycles
        drop(_policy(site, "p2", 2, seed=2), ex)
        s.wait_for(lambda: s.events("update_confirmed"), "confirmation", pump=True)
        assert s.events("update_accepted")[0]["detail"]["version"] == 2
        # corrupt: passes its hash and the finiteness check, fails the dry run
        drop(_policy(site, "p3", 3, corrupt=True, check=False), ex)
        rej = s.wait_for(lambda: s.events("update_rejected"), "rejection", pump=True)
        assert "non-finite action probabilities" in rej[0]["detail"]["reason"]
        # replay of the accepted v2 under another name
        drop(site["tmp"] / "p2", ex, name="p2-replayed")
        rej = s.wait_for(lambda: s.events("update_rejected")[1:], "replay", pump=True)
        assert "not above the last policy version 3" in rej[0]["detail"]["reason"]
        # hostile: a link out of the exchange directory
        os.symlink("/etc", ex / "etc-link")
        rej = s.wait_for(lambda: s.events("update_rejected")[2:], "link", pump=True)
        assert "symbolic link" in rej[0]["detail"]["reason"]
        # passes the dry run, fails the health check on a fast body rate: rolled back to v2
        k = site["mission"].observation_spec.index("omega_BN_B[0]")
        drop(_policy(site, "p4", 4, blowup=(k, 1.5)), ex)
        s.wait_for(lambda: [e for e in s.events("update_accepted")
                            if e["detail"]["version"] == 4], "v4 accepted", pump=True)
        scale = math.degrees(site["mission"].observation_spec.components[k].scale)
        s.send(1, rate_x_deg_s=4.0 * scale)  # 4 x the rate's scale: the logits overflow
        rb = s.wait_for(lambda: s.events("update_rolled_back"), "rollback", pump=True)
        assert rb[0]["detail"]["version"] == 4 and rb[0]["detail"]["restored"] == 2
        assert "non-finite" in rb[0]["detail"]["reason"]
        n = len(s.decisions())
        s.send(3)
        s.wait_for(lambda: len(s.decisions()) >= n + 3, "decisions after the rollback")
        assert all(d["action"] is not None for d in s.decisions()[n:])
    finally:
        rc = s.stop()
    assert rc == 0
    assert sorted(p.name for p in ex.iterdir()) == [".state", "archive", "rejected"]


@pytest.mark.parametrize("point,expect_version", [("slot", None), ("commit", 2), ("moved", 2)])
def test_kill_during_a_swap_restarts_on_old_or_new_never_a_mix(site, point, expect_version):
    """A kill before the commit, at it, or after the entry's move: the restart runs the old or
    the new policy whole, and ``update_accepted`` is sent exactly once (never "replay")."""
    from flight_bundle.bundle import load_bundle
    from flight_bundle.inference import NumpyPolicy
    from flight_bundle.translator import Translator
    from schemas.bundle import PolicyMeta

    ex, outbox = site["exchange"], site["tmp"] / "outbox"
    s = Serve(site["bundle"], ex, outbox, env={"FLIGHT_BUNDLE_UPDATE_FAULT": point})
    s.send(3)
    upd = _policy(site, "p2", 2, seed=2)
    drop(upd, ex)
    end = time.monotonic() + 20
    while s.proc.poll() is None and time.monotonic() < end:
        s.send()
    assert s.proc.wait(timeout=5) == -signal.SIGKILL
    s.sock.close()
    s = Serve(site["bundle"], ex, outbox)
    try:
        restored = s.events("update_restored")[-1]["detail"]
        active = json.loads(restored["active"])
        assert active.get("policy") == expect_version
        if point == "slot":  # nothing was committed: the update is taken again, whole
            s.wait_for(lambda: s.events("update_accepted"), "re-acceptance", pump=True)
        n = len(s.decisions())
        s.send(1)
        d = s.wait_for(lambda: s.decisions()[n:], "a decision")[0]
    finally:
        assert s.stop() == 0
    acc = s.events("update_accepted")
    assert [e["detail"]["version"] for e in acc] == [2], s.events()
    assert acc[0]["detail"]["moved_to"].startswith("archive/")
    assert not s.events("update_rejected") and not s.events("update_error"), s.events()
    assert sorted(p.name for p in ex.iterdir()) == [".state", "archive", "rejected"]
    bundle = load_bundle(site["bundle"])
    meta = PolicyMeta.model_validate_json((upd / "policy.json").read_bytes())
    with np.load(upd / "policy.npz") as z:
        new = NumpyPolicy(meta, {k: z[k] for k in z.files})
    obs = Translator(bundle.translator, bundle.observation_spec).translate(
        record(s.t)).observation
    got = np.array(list(d["probs"].values()))
    np.testing.assert_allclose(got, new.probs(obs), rtol=1e-12)  # the new policy, complete
    assert not np.allclose(got, bundle.policy.probs(obs))


def test_kill_after_committing_a_refusal_sends_it_once_with_the_true_reason(site):
    ex, outbox = site["exchange"], site["tmp"] / "outbox"
    s = Serve(site["bundle"], ex, outbox, env={"FLIGHT_BUNDLE_UPDATE_FAULT": "reject"})
    s.send(3)
    drop(_policy(site, "p3", 3, corrupt=True, check=False), ex)
    end = time.monotonic() + 20
    while s.proc.poll() is None and time.monotonic() < end:
        s.send()
    assert s.proc.wait(timeout=5) == -signal.SIGKILL
    s.sock.close()
    assert not s.events("update_rejected")  # killed before it was sent
    s = Serve(site["bundle"], ex, outbox)
    try:
        drop(_policy(site, "p4", 4, seed=4), ex)  # the next update is not blocked
        s.wait_for(lambda: s.events("update_accepted"), "the next update", pump=True)
    finally:
        assert s.stop() == 0
    rej = s.events("update_rejected")
    assert len(rej) == 1, rej
    assert "non-finite action probabilities" in rej[0]["detail"]["reason"]
    assert rej[0]["detail"]["moved_to"].startswith("rejected/")
    assert [e["detail"]["version"] for e in s.events("update_accepted")] == [4]


def test_rejected_replaced_by_a_link_while_serving_moves_nothing_out(site):
    ex, outside = site["exchange"], site["tmp"] / "outside"
    outside.mkdir()
    s = Serve(site["bundle"], ex, site["tmp"] / "outbox")
    try:
        s.send(2)
        os.rename(ex / "rejected", site["tmp"] / "old-rejected")
        os.symlink(outside, ex / "rejected")
        for i in range(5):
            (ex / f"junk{i}").write_bytes(b"x")
        s.wait_for(lambda: len(s.events("update_rejected")) >= 6, "junk and the link refused",
                   pump=True)
        drop(_policy(site, "p2", 2, seed=2), ex)
        s.wait_for(lambda: s.events("update_accepted"), "an update after it", pump=True)
    finally:
        assert s.stop() == 0
    assert list(outside.iterdir()) == []
    refused = [e for e in s.events("update_error") if e["detail"]["status"] == "refused"]
    assert len(refused) == 1 and "rejected: replaced by a symbolic link" in \
        refused[0]["detail"]["reason"]
    assert sorted(p.name for p in ex.iterdir()) == [".state", "archive", "rejected"]
    assert not (ex / "rejected").is_symlink()
