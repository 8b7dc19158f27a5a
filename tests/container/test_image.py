"""The real onboard image, run with the deployment's hardened ``docker run`` line.

Telemetry goes in over the container's loopback, packets come out in the mounted outbox and are
decoded on the host with ``pipeline downlink decode``; signed updates are dropped into the
mounted exchange from the host; the container is killed, restarted, stalled and stopped.
"""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import uuid
from pathlib import Path

import numpy as np
import pytest

from container import build
from flight_bundle.downlink.journal import JOURNAL_FILE, read_journal
from tests.container.harness import UID, Agent, own, update_state
from tests.flight_bundle.updates.kit import drop, policy_files, record

pytestmark = pytest.mark.slow  # containers start in seconds, the first build takes minutes

PIPELINE = str(Path(sys.executable).with_name("pipeline"))
#: Distributions that must never be in the flight image (training-only or ground-only).
FORBIDDEN = {"torch", "stable-baselines3", "gymnasium", "hydra-core", "omegaconf", "polars",
             "pyarrow", "matplotlib", "unyt", "sympy", "typer", "rich", "pyyaml", "ray", "bsk",
             "numba", "pip", "setuptools", "cubesat-rl-pipeline-ground"}


@pytest.fixture
def agent(docker, flight_image, site):
    a = Agent(docker, flight_image, f"flight-test-{uuid.uuid4().hex[:8]}", site["bundle"],
              site["exchange"], site["outbox"])
    yield a
    a.remove()


def _in_image(docker, image, code: str) -> str:
    result = subprocess.run([docker, "run", "--rm", "--network=none", "--read-only",
                             "--entrypoint", "python", image, "-c", code],
                            capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    return result.stdout


def _decode(outbox: Path, bundle: Path, out: Path) -> str:
    """``pipeline downlink decode`` on the host, as the ground runs it; its report."""
    result = subprocess.run([PIPELINE, "downlink", "decode", str(outbox), "--out", str(out),
                             "--bundle", str(bundle)], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    return result.stdout


def _policy_update(site, name: str, version: int, seed: int) -> Path:
    """A signed policy update made with the ground's own CLI (``pipeline update make``)."""
    npz, meta = policy_files(site["mission"], seed=seed)
    src = site["tmp"] / f"{name}.src"
    src.mkdir()
    (src / "policy.npz").write_bytes(npz)
    (src / "policy.json").write_bytes(meta)
    out = site["tmp"] / name
    result = subprocess.run([PIPELINE, "update", "make", "policy", str(src / "policy.npz"),
                             str(src / "policy.json"), "--bundle", str(site["bundle"]), "--key",
                             str(site["keys"]), "--out", str(out), "--version", str(version)],
                            capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    return out


def _drop(update: Path, exchange: Path, name: str | None = None) -> Path:
    """The uplink writes as the runtime user: files first, the signed manifest last."""
    return own(drop(update, exchange, name))


def test_image_holds_the_flight_runtime_only(docker, flight_image):
    code = ("import importlib.metadata as m, json, shutil, os; print(json.dumps({"
            "'dists': sorted(d.metadata['Name'].lower().replace('_', '-') for d in m.distributions()),"
            "'pipeline': shutil.which('pipeline'), 'pip': shutil.which('pip'),"
            "'uid': os.getuid()}))")
    got = json.loads(_in_image(docker, flight_image, code))
    assert {"numpy", "pydantic", "zstandard", "pynacl", "spacepackets",
            "cubesat-rl-pipeline"} <= set(got["dists"])
    assert not set(got["dists"]) & FORBIDDEN, set(got["dists"]) & FORBIDDEN
    assert got["pipeline"] is None and got["pip"] is None and got["uid"] == UID
    # no ground package even as a module of the installed project
    assert _in_image(docker, flight_image, "import importlib.util as u; "
                     "print([n for n in ('twin', 'pipeline', 'torch') if u.find_spec(n)])"
                     ).strip() == "[]"
    cfg = json.loads(subprocess.run([docker, "image", "inspect", "--format", "{{json .Config}}",
                                     flight_image], capture_output=True, text=True).stdout)
    assert cfg["User"] == f"{UID}:{UID}"
    assert cfg["Healthcheck"]["Test"][:3] == ["CMD", "flight-bundle", "health"]
    assert cfg["Labels"]["org.opencontainers.image.version"] == build.project_version()
    assert flight_image.endswith(":" + build.project_version())


def test_layers_above_the_base_stay_under_130_mb(docker, flight_image):
    def size(ref):
        return int(subprocess.run([docker, "image", "inspect", "--format", "{{.Size}}", ref],
                                  capture_output=True, text=True, check=True).stdout)

    above = size(flight_image) - size(build.BASE_TAG)
    assert 0 < above < 130e6, above  # the paper's lesson: a multi-stage build keeps it small


def test_serves_as_on_orbit_and_the_ground_decodes_its_packets(agent, site):
    agent.run()
    n = 100  # 300 s apart: several 6 h pass windows, each closed into packets
    agent.pump(n, record)
    agent.wait_for(lambda: list(site["outbox"].glob("*.pkt")), "downlink packets")
    took = agent.stop()
    assert took < 10 and agent.state()["ExitCode"] == 0, agent.logs()
    summary = agent.summary()
    assert summary["cycles"] == n and summary["recommendations"] == n, summary
    assert not (site["outbox"] / JOURNAL_FILE).exists()  # the open window was flushed
    report = " ".join(_decode(site["outbox"], site["bundle"], site["tmp"] / "d.parquet").split())
    assert f"{n} decision rows" in report and "rows lost: none counted" in report, report
    import polars as pl

    table = pl.read_parquet(site["tmp"] / "d.parquet")
    assert table.height == n and table["action"].null_count() == 0
    assert set(table["action"].unique()) <= set(site["mission"].action_spec.names)
    # every file the container wrote belongs to its user, nothing else was writable
    assert {p.stat().st_uid for p in site["outbox"].iterdir()} == {UID}


def test_signed_update_applied_and_a_forged_one_refused(agent, site):
    from pipeline.downlink.decode import decode

    ex = site["exchange"]
    agent.run()
    agent.pump(5, record)
    good = _policy_update(site, "p2", 2, seed=2)
    _drop(good, ex)
    agent.wait_for(lambda: (update_state(ex).get("active") or {}).get("policy"),
                   "the update to be active", pump=lambda: agent.pump(1, record))
    agent.pump(5, record)  # the trial's health cycles
    agent.wait_for(lambda: update_state(ex).get("trial") is None, "the trial to end",
                   pump=lambda: agent.pump(1, record))
    # forged: a manifest changed after signing (its version raised)
    forged = site["tmp"] / "p9-forged"
    shutil.copytree(good, forged)
    manifest = json.loads((forged / "update.json").read_text())
    manifest["version"] = 9
    (forged / "update.json").write_text(json.dumps(manifest))
    _drop(forged, ex)
    agent.wait_for(lambda: list((ex / "rejected").glob("*-p9-forged")), "the forged update refused",
                   pump=lambda: agent.pump(1, record))
    agent.pump(80, record)  # close a pass window so the events go down
    assert agent.stop() < 10 and agent.state()["ExitCode"] == 0
    d = decode([site["outbox"]])
    kinds = d.events["kind"].to_list()
    assert "update_accepted" in kinds and "update_confirmed" in kinds, kinds
    details = [json.loads(x) for x, k in zip(d.events["detail"].to_list(), kinds, strict=True)
               if k == "update_rejected"]
    assert details and "signature" in json.dumps(details[0]), details
    assert [p.name.split("-", 1)[1] for p in (ex / "archive").iterdir() if p.is_dir()] == ["p2"]
    assert update_state(ex)["versions"]["policy"] == 2  # the forgery consumed nothing


@pytest.mark.parametrize("point,expect", [("slot", {None}), ("commit", {2}),
                                          ("docker-kill", {None, 2})],
                         ids=["slot", "commit", "docker-kill"])
def test_killed_during_a_swap_restarts_on_old_or_new_never_a_mix(agent, site, point, expect):
    """Killed during a swap: the serve process SIGKILLed right after the slot is written (before
    the commit) or right after the commit (``FLIGHT_BUNDLE_UPDATE_FAULT``), or the container
    ``docker kill``ed from the host as soon as the slot copy starts (either side of the
    commit). A new container on the same mounts restarts on the old or the new policy whole,
    takes an uncommitted update again, acknowledges it once, and the outbox loses no more than
    the declared bound."""
    from flight_bundle.bundle import load_bundle
    from flight_bundle.inference import NumpyPolicy
    from flight_bundle.translator import Translator
    from pipeline.downlink.decode import decode
    from schemas.bundle import PolicyMeta

    ex, outbox = site["exchange"], site["outbox"]
    agent.run(env={} if point == "docker-kill" else {"FLIGHT_BUNDLE_UPDATE_FAULT": point})
    agent.pump(3, record)
    upd = _policy_update(site, "p2", 2, seed=2)
    _drop(upd, ex)
    if point == "docker-kill":
        state = ex / ".state"
        agent.wait_for(lambda: any((state / d).is_dir() and any((state / d).iterdir())
                                   for d in ("staging", "slots")), "the swap to start",
                       pump=lambda: agent.pump(1, record))
        agent.kill()
    else:
        agent.wait_for(lambda: not agent.state().get("Running"), "the kill at " + point,
                       pump=lambda: agent.pump(1, record))
    assert agent.state()["ExitCode"] == 128 + signal.SIGKILL
    journal = read_journal(outbox / JOURNAL_FILE)
    assert journal is not None and journal.rows  # the open window's write-ahead
    queued, t_kill = len(journal.rows), agent.t
    agent.run()  # the restart: the same mounts, no fault
    # uncommitted: the update is taken again, whole; committed: it is in force from the start
    agent.wait_for(lambda: (update_state(ex).get("active") or {}).get("policy"),
                   "the update in force", pump=lambda: agent.pump(1, record))
    before = agent.t
    agent.pump(4, record)
    assert agent.stop() < 10
    d = decode([outbox])
    assert d.lost_rows().get("crash", 0) <= 1, d.losses  # the declared bound: one row
    # every row the killed process had queued went down after the restart
    assert d.decisions.filter(d.decisions["time [s]"] <= t_kill).height == queued
    events = list(zip(d.events["kind"].to_list(), map(json.loads, d.events["detail"].to_list()),
                      strict=True))
    restored = [json.loads(x["active"]) for k, x in events if k == "update_restored"]
    assert len(restored) == 2 and restored[0] == {}, restored  # the first start, the restart
    assert restored[1].get("policy") in expect, restored[1]
    assert [x["version"] for k, x in events if k == "update_accepted"] == [2], events
    assert not [k for k, _ in events if k in ("update_rejected", "update_error")], events
    bundle = load_bundle(site["bundle"])
    meta = PolicyMeta.model_validate_json((upd / "policy.json").read_bytes())
    with np.load(upd / "policy.npz") as z:
        new = NumpyPolicy(meta, {k: z[k] for k in z.files})
    tr = Translator(bundle.translator, bundle.observation_spec)
    names = list(site["mission"].action_spec.names)
    last = d.decisions.filter(d.decisions["time [s]"] > before)
    assert last.height == 4
    for row in last.iter_rows(named=True):
        obs = tr.translate(record(row["time [s]"])).observation
        got = np.array([row[f"prob.{a} [1]"] for a in names])
        want_new, want_old = new.probs(obs), bundle.policy.probs(obs)
        assert np.abs(got - want_new).max() < 2e-3, (got, want_new, want_old)
        assert np.abs(got - want_old).max() > 2e-3  # not the old one, nor a blend


def test_docker_kill_loses_at_most_the_declared_bound_and_restart_resends(agent, site):
    from pipeline.downlink.decode import decode

    outbox = site["outbox"]
    agent.run()
    m = 40
    agent.pump(m, record)
    agent.wait_for(lambda: (j := read_journal(outbox / JOURNAL_FILE)) is not None
                   and len(j.rows) + _packed(outbox) >= m, "the rows queued")
    agent.kill()
    assert agent.state()["ExitCode"] == 128 + signal.SIGKILL
    d = decode([outbox])
    assert d.decisions.height + d.lost_rows().get("crash", 0) == m, d.losses
    agent.start()  # docker start: the same container, its window write-ahead sent first
    agent.pump(3, record)
    assert agent.stop() < 10 and agent.state()["ExitCode"] == 0
    d = decode([outbox])
    assert d.decisions.height == m + 3 and d.lost_rows() == {}, d.losses
    assert "downlink_recovered" in d.events["kind"].to_list()


def _packed(outbox: Path) -> int:
    """Rows already in packets (decoded), for the kill test's wait."""
    from pipeline.downlink.decode import decode

    return decode([outbox]).decisions.height if list(outbox.glob("*.pkt")) else 0


def test_health_check_turns_unhealthy_when_the_loop_stalls(agent, site):
    # the image's check with a short bound, run every second
    agent.run("--health-cmd=flight-bundle health --max-age 8", "--health-interval=1s",
              "--health-retries=2", "--health-start-period=0s")
    agent.wait_for(lambda: agent.health() == "healthy", "healthy", timeout=30)
    agent.signal_serve(signal.SIGSTOP)  # the loop stalls: no more heartbeats
    try:
        agent.wait_for(lambda: agent.health() == "unhealthy", "unhealthy", timeout=40)
    finally:
        agent.signal_serve(signal.SIGCONT)
    agent.wait_for(lambda: agent.health() == "healthy", "healthy again", timeout=30)
    assert agent.stop() < 10 and agent.state()["ExitCode"] == 0


def test_docker_stop_closes_the_sink_within_the_stop_timeout(agent, site):
    from pipeline.downlink.decode import decode

    agent.run()
    agent.pump(30, record)  # inside one open window: only a clean close sends it
    agent.wait_for(lambda: (j := read_journal(site["outbox"] / JOURNAL_FILE)) is not None
                   and len(j.rows) == 30, "the rows queued")
    took = agent.stop(timeout_s=10)
    assert took < 10, took  # well before docker would SIGKILL
    assert agent.state()["ExitCode"] == 0, agent.logs()
    assert not (site["outbox"] / JOURNAL_FILE).exists()
    d = decode([site["outbox"]])
    assert d.decisions.height == 30 and d.lost_rows() == {}
    assert d.events["kind"].to_list()[-1] == "stop"
