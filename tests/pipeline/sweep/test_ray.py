"""Sweeps on a real local Ray cluster (head + one worker node, 1 CPU each, on 127.0.0.1).

Each test runs a two-trial sweep through the cluster and SIGKILLs the Ray worker process that
is training one of the trials once it has written a checkpoint; Ray must resubmit the trial, the
new attempt must continue from that checkpoint (not from zero), and the sweep must end with both
trials in its table. One test uses the stand-in stages of test_sweep.py (fast, exact timing);
the other the real PPO train stage on the real twin env, on a tiny budget.

Skipped when Ray is not installed (``pip install -e '.[ray]'``).
"""

from __future__ import annotations

import csv
import json
import os
import signal
import threading
import time
from pathlib import Path

import pytest

from pipeline.sweep.driver import run_sweep
from pipeline.sweep.executors.worker import read_attempts
from pipeline.sweep.expand import expand
from pipeline.sweep.table import TABLE_CSV
from pipeline.sweep.trial import TRIALS_DIR
from tests.pipeline.sweep.test_sweep import STEP_ENV, fake_stages, mission_dir
from tests.pipeline.tiny import SHORT_DOWNLINK_TRAINING, SMALL_WARM_START, TINY_TRAIN

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[3]
#: [bytes] Object store per node (Ray's floor is 75 MiB; trials pass only small records).
STORE = 80 * 1024 * 1024
REAL_TINY = [*TINY_TRAIN, "train.eval_episodes=2", *SMALL_WARM_START, *SHORT_DOWNLINK_TRAINING]


@pytest.fixture(scope="module")
def cluster():
    """A head and a worker node on 127.0.0.1, torn down (nodes and their workers) at the end."""
    env = {
        # Single host: Ray binds its nodes to the loopback address, not the default route's.
        "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0",
        # Workers import the stand-in stages from tests/ and sleep in them (see test_sweep).
        "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")])),
        STEP_ENV: "0.4",
        "RAY_USAGE_STATS_ENABLED": "0",
    }
    saved = {k: os.environ.get(k) for k in env}
    os.environ.update(env)
    ray = pytest.importorskip("ray")
    from ray._private import ray_constants
    from ray.cluster_utils import Cluster

    ray_constants.ENABLE_RAY_CLUSTER = False  # in case Ray was imported before the env was set
    node = {"num_cpus": 1, "object_store_memory": STORE}
    c = Cluster(initialize_head=True, head_node_args={**node, "include_dashboard": False})
    try:
        c.add_node(**node)
        c.wait_for_nodes()
        yield c
    finally:
        if ray.is_initialized():
            ray.shutdown()
        c.shutdown()
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _nodes_on_loopback(cluster) -> list[str]:
    import ray

    ray.init(address=cluster.address, log_to_driver=False, configure_logging=False)
    try:
        return [n["NodeManagerAddress"] for n in ray.nodes() if n["Alive"]]
    finally:
        ray.shutdown()


class Killer(threading.Thread):
    """SIGKILL the worker process of one trial once its partial train dir has a checkpoint."""

    def __init__(
        self, trials_root: Path, trial_id: str, ready, timeout_s: float = 240.0, action=None
    ):
        super().__init__(daemon=True)
        self.dir = trials_root / trial_id
        self.ready = ready
        self.timeout_s = timeout_s
        self.action = action or (lambda pid: os.kill(pid, signal.SIGKILL))
        self.killed_pid: int | None = None
        self.checkpoint_at_kill: str | None = None

    def run(self) -> None:
        deadline = time.time() + self.timeout_s
        while time.time() < deadline and self.killed_pid is None:
            attempts = read_attempts(self.dir)
            partial = next(iter(self.dir.glob(".train.partial-*")), None)
            found = self.ready(partial) if attempts and partial is not None else None
            if found:
                pid = attempts[-1]["pid"]
                self.action(pid)
                self.killed_pid, self.checkpoint_at_kill = pid, found
                return
            time.sleep(0.05)


def _ray_executor(cluster):
    from pipeline.sweep.executors import make_executor

    return make_executor("ray", address=cluster.address, cpus_per_trial=1, max_retries=2)


def _fake_checkpoint(partial: Path) -> str | None:
    cks = sorted((partial / "checkpoints").glob("ckpt-*.json"))
    return cks[-1].stem if len(cks) >= 3 else None


def test_cluster_nodes_are_on_loopback(cluster):
    assert _nodes_on_loopback(cluster) == ["127.0.0.1", "127.0.0.1"]


def test_two_trial_sweep_survives_a_killed_worker(cluster, tmp_path):
    path = mission_dir(tmp_path, "  timesteps: 12\n  learning_rate: [1.0e-4, 3.0e-4]\n")
    trials = expand([path])
    sweep = tmp_path / "storage" / "sweep"
    killer = Killer(sweep / TRIALS_DIR, trials[0].trial_id, _fake_checkpoint)
    killer.start()
    notes: list[str] = []
    result = run_sweep(trials, _ray_executor(cluster), sweep, log=notes.append,
                       stages=fake_stages())
    killer.join(1)
    assert killer.killed_pid is not None, "the trial finished before it could be killed"
    rows = {r.trial_id: r for r in result.rows}
    killed, other = rows[trials[0].trial_id], rows[trials[1].trial_id]
    assert killed.status == other.status == "done"
    assert killed.attempts == 2 and other.attempts == 1
    assert killed.train_status == "resumed" and other.train_status == "ran"
    train_dir = Path(killed.run_dir) / "train"
    starts = [int(x) for x in (train_dir / "starts.txt").read_text().split()]
    at_kill = int(killer.checkpoint_at_kill.split("-")[1])
    assert starts[0] == 0 and starts[1] >= at_kill  # continued from its checkpoint, not zero
    pids = {json.loads(p.read_text())["pid"] for p in (train_dir / "checkpoints").glob("*.json")}
    assert killer.killed_pid in pids and len(pids) == 2  # both attempts wrote checkpoints
    assert len(sorted((train_dir / "checkpoints").glob("ckpt-*.json"))) == 12
    with (sweep / TABLE_CSV).open() as f:
        table = list(csv.DictReader(f))
    assert [r["trial_id"] for r in table] == [t.trial_id for t in trials]
    assert [r["status"] for r in table] == ["done", "done"]
    assert table[0]["attempts"] == "2"
    assert result.best.trial_id == trials[1].trial_id  # lr 3e-4 scores higher
    assert (Path(result.best.run_dir) / "bundle" / "manifest.json").exists()
    assert result.best.validation_pass_rate == pytest.approx(3 / 4)
    assert any("2 attempts" in n for n in notes), notes


def _real_checkpoint(partial: Path) -> str | None:
    """The newest PPO checkpoint (ckpt-0 is the warm start's clone, before any PPO update)."""
    cks = [p for p in sorted(partial.glob("checkpoints/seed-*/ckpt-*.json"))
           if int(p.stem.split("-")[1]) > 0]
    return cks[-1].stem if cks else None


def test_real_training_sweep_resumes_a_killed_trial_from_its_checkpoint(cluster, tmp_path):
    from pipeline.stages.train import TrainStage
    from tests.pipeline.sweep.test_sweep import FakeTwin

    # The real PPO train stage on the real twin env; the twin stage (a check_env and baseline
    # scoring pass) is stood in for, as the train tests do: it is not what this test is about.

    overrides = [*REAL_TINY, "train.timesteps=2048", "train.learning_rate=1e-4,3e-4"]
    trials = expand([ROOT / "missions" / "lime.yaml"], overrides)
    sweep = tmp_path / "sweep"
    killer = Killer(sweep / TRIALS_DIR, trials[0].trial_id, _real_checkpoint, timeout_s=600)
    killer.start()
    result = run_sweep(trials, _ray_executor(cluster), sweep, finish_best=False,
                       stages=[FakeTwin(), TrainStage()])
    killer.join(1)
    assert killer.killed_pid is not None, "the trial finished before it could be killed"
    rows = {r.trial_id: r for r in result.rows}
    killed = rows[trials[0].trial_id]
    assert [r.status for r in result.rows] == ["done", "done"], [r.error for r in result.rows]
    assert killed.attempts == 2 and killed.train_status == "resumed"
    summary = json.loads((Path(killed.run_dir) / "train" / "stage.json").read_text())["summary"]
    at_kill = int(killer.checkpoint_at_kill.split("-")[1])
    assert summary["metrics"]["resumed_from"] >= at_kill > 0
    for row in result.rows:
        assert 0.0 <= row.survival_rate <= 1.0 and row.mean_return is not None
    assert (sweep / TABLE_CSV).exists()


def test_cli_runs_a_sweep_on_the_cluster(cluster, tmp_path, monkeypatch):
    from typer.testing import CliRunner

    from pipeline.cli.app import app
    from tests.pipeline.sweep.test_sweep import _fake_split

    path = mission_dir(tmp_path, "  timesteps: 2\n  seeds: [0, 1]\n")
    monkeypatch.setattr("pipeline.sweep.executors.worker.trial_stages", _fake_split)
    args = ["run", str(path), "--executor", "ray", "--address", cluster.address,
            "--storage", str(tmp_path / "shared")]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "sweep of 2 trials on ray" in result.output
    (sweep,) = (tmp_path / "shared" / "sweeps").iterdir()
    saved = json.loads((sweep / "sweep.json").read_text())
    assert saved["executor"]["address"] == cluster.address
    assert [t["settings"] for t in saved["trials"]] == [{"train.seeds": 0}, {"train.seeds": 1}]
    assert [t["status"] for t in saved["trials"]] == ["done", "done"]


def test_without_an_address_a_private_instance_runs_the_trials(cluster, tmp_path):
    from pipeline.sweep.executors import make_executor

    path = mission_dir(tmp_path, "  timesteps: 2\n  seeds: [0, 1]\n")
    runner = make_executor("ray", num_cpus=1)
    result = run_sweep(expand([path]), runner, tmp_path / "sweep", stages=fake_stages())
    assert [r.status for r in result.rows] == ["done", "done"]
    import ray

    assert not ray.is_initialized()  # the private instance is shut down again
    assert _nodes_on_loopback(cluster) == ["127.0.0.1", "127.0.0.1"]  # the cluster is untouched


def test_a_lost_worker_node_is_retried_on_the_head(cluster, tmp_path):
    """Remove the worker node (raylet and its workers) mid-sweep; its trial moves to the head."""
    path = mission_dir(tmp_path, "  timesteps: 12\n  learning_rate: [1.0e-4, 3.0e-4]\n")
    trials = expand([path])
    sweep = tmp_path / "sweep"
    (worker,) = cluster.worker_nodes

    def both_checkpointed(partial: Path) -> str | None:
        # Whichever trial is on the worker node must have started and checkpointed.
        others = [next(iter((sweep / TRIALS_DIR / t.trial_id).glob(".train.partial-*")), None)
                  for t in trials[1:]]
        if any(o is None or _fake_checkpoint(o) is None for o in others):
            return None
        return _fake_checkpoint(partial)

    killer = Killer(sweep / TRIALS_DIR, trials[0].trial_id, both_checkpointed,
                    action=lambda _pid: cluster.remove_node(worker))
    killer.start()
    try:
        result = run_sweep(trials, _ray_executor(cluster), sweep, finish_best=False,
                           stages=fake_stages())
        killer.join(1)
        assert killer.killed_pid is not None, "the sweep finished before the node was removed"
    finally:
        cluster.add_node(num_cpus=1, object_store_memory=STORE)  # for tests that follow
    assert [r.status for r in result.rows] == ["done", "done"], [r.error for r in result.rows]
    retried = [r for r in result.rows if r.attempts == 2]
    assert len(retried) == 1 and sum(r.attempts for r in result.rows) == 3
    starts = [int(x) for x in (Path(retried[0].run_dir) / "train" / "starts.txt").read_text()
              .split()]
    assert starts[0] == 0 and starts[1] > 0 and retried[0].train_status == "resumed"


def test_cli_real_stages_sweep_on_the_cluster_validates_and_bundles_the_best(cluster, tmp_path):
    """All four stages: twin and train per trial on the cluster, validate and bundle after."""
    from typer.testing import CliRunner

    from pipeline.cli.app import app

    small_validate = [
        "validate.survival_episodes=2", "validate.backgrounds_per_cell=2",
        "validate.background_episodes=1", 'validate.survival_duration="1 day"',
        'validate.background_duration="1 day"',
    ]
    args = ["run", str(ROOT / "missions" / "lime.yaml"), *REAL_TINY, *small_validate,
            "train.timesteps=512", "train.seeds=[0,1]", "--executor", "ray", "--address",
            cluster.address, "--out", str(tmp_path / "sweep"), "--force"]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    with (tmp_path / "sweep" / TABLE_CSV).open() as f:
        table = list(csv.DictReader(f))
    assert [r["train.seeds"] for r in table] == ["0", "1"]
    assert [r["status"] for r in table] == ["done", "done"]
    (best,) = [r for r in table if r["best"] == "True"]
    assert 0.0 <= float(best["validation_pass_rate"]) <= 1.0
    assert all(r["validation_pass_rate"] == "" for r in table if r is not best)
    best_dir = Path(best["run_dir"])
    assert (best_dir / "validate" / "report.json").exists()
    assert (best_dir / "bundle" / "stage.json").exists()
    assert (tmp_path / "sweep" / "best").resolve() == best_dir.resolve()


def test_a_trial_out_of_retries_is_a_failed_row_and_the_sweep_goes_on(cluster, tmp_path):
    from pipeline.sweep.executors import make_executor

    path = mission_dir(tmp_path, "  timesteps: 12\n  learning_rate: [1.0e-4, 3.0e-4]\n")
    trials = expand([path])
    sweep = tmp_path / "sweep"
    killer = Killer(sweep / TRIALS_DIR, trials[1].trial_id, _fake_checkpoint)
    killer.start()
    runner = make_executor("ray", address=cluster.address, max_retries=0)
    result = run_sweep(trials, runner, sweep, stages=fake_stages())
    killer.join(1)
    assert killer.killed_pid is not None
    ok, lost = result.rows
    assert ok.status == "done" and ok.best
    assert lost.status == "failed" and lost.attempts == 1
    assert "WorkerCrashedError" in lost.error or "died" in lost.error, lost.error
    with (sweep / TABLE_CSV).open() as f:
        assert [r["status"] for r in csv.DictReader(f)] == ["done", "failed"]
