"""End to end: the real `pipeline run` CLI on the real twin with a tiny budget (slow).

* the whole pipeline runs, prints its summary table, and a rerun skips every stage;
* a train setting override reruns train (and what follows) but not the twin;
* `kill -9` of the CLI mid-training, then the same command, continues from the last checkpoint.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.pipeline.tiny import SHORT_DOWNLINK_TRAINING, SMALL_WARM_START

ROOT = Path(__file__).resolve().parents[3]
PIPELINE = [sys.executable, "-c", "from pipeline.cli.app import main; main()"]
TINY = [
    "train.n_envs=8",
    "train.n_steps=64",
    "train.batch_size=512",
    "train.n_epochs=1",
    "train.checkpoint_every_episodes=1",
    "train.eval_episodes=2",
    'train.eval_duration="1 day"',
    'train.episode_duration="1 day"',
    'episode.duration="1 day"',
    "validate.survival_episodes=2",
    'validate.survival_duration="1 day"',
    "validate.backgrounds_per_cell=2",
    "validate.background_episodes=1",
    'validate.background_duration="1 day"',
    *SMALL_WARM_START,
    *SHORT_DOWNLINK_TRAINING,
]

pytestmark = pytest.mark.slow


def pipeline(*args: str, timeout: float = 300) -> subprocess.CompletedProcess:
    env = {**os.environ, "COLUMNS": "200"}
    return subprocess.run(
        [*PIPELINE, *args], cwd=ROOT, env=env, capture_output=True, text=True, timeout=timeout
    )


def stages(run_dir: Path) -> dict[str, str]:
    record = json.loads((run_dir / "run.json").read_text())
    return {s["name"]: s["status"] for s in record["stages"]}


def test_pipeline_run_end_to_end_then_cached_then_train_override(tmp_path):
    out = tmp_path / "run"
    first = pipeline("run", "missions/lime.yaml", *TINY, "train.timesteps=1024", "--force",
                     "--out", str(out))
    assert first.returncode == 0, first.stderr
    assert "pipeline run:" in first.stdout  # the summary table
    assert stages(out)["twin"] == "ran" and stages(out)["train"] == "ran"
    assert (out / "train" / "best" / "policy.zip").is_file()
    assert (out / "train" / "learning_curve.png").stat().st_size > 1000
    assert "name: lime" in (out / "mission.yaml").read_text()
    assert str(out / "train" / "best" / "policy.zip") in first.stdout.replace("\n", "")
    twin = json.loads((out / "twin" / "twin.json").read_text())
    assert twin["check_env"] == "passed" and twin["deterministic"]
    assert {b["policy"] for b in twin["baselines"]} >= {"rule-based", "always drift"}

    again = pipeline("run", "missions/lime.yaml", *TINY, "train.timesteps=1024", "--force",
                     "--out", str(out))
    assert again.returncode == 0, again.stderr
    assert set(stages(out).values()) == {"cached"}
    assert "train: up to date" in again.stderr

    changed = pipeline("run", "missions/lime.yaml", *TINY, "train.timesteps=1536", "--force",
                       "--out", str(out))
    assert changed.returncode == 0, changed.stderr
    status = stages(out)
    assert status["twin"] == "cached" and status["train"] == "ran"
    assert all(status[s] == "ran" for s in status if s not in ("twin", "train"))


def test_bad_stage_name_is_a_clear_error(tmp_path):
    result = pipeline("run", "missions/lime.yaml", "--only", "trian", "--out", str(tmp_path))
    assert result.returncode == 2
    assert "error: --only: no stage 'trian' (did you mean 'train'?)" in result.stderr
    assert "Traceback" not in result.stderr


def test_kill_9_mid_training_then_same_command_continues_from_checkpoint(tmp_path):
    out = tmp_path / "run"
    base = [*PIPELINE, "run", "missions/lime.yaml", *TINY, "train.timesteps=12288",
            "--out", str(out)]
    subprocess.run([*base, "--only", "twin"], cwd=ROOT, check=True, capture_output=True,
                   timeout=300)
    args = [*base, "--from", "train"]
    proc = subprocess.Popen(args, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    pattern = ".train.partial-*/checkpoints/seed-0/ckpt-*.json"
    deadline = time.time() + 240
    while time.time() < deadline and len(list(out.glob(pattern))) < 2:
        if proc.poll() is not None:
            pytest.fail(f"pipeline ended before the kill: {proc.stderr.read().decode()[-2000:]}")
        time.sleep(0.1)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done_before = sorted(int(p.stem.split("-")[1]) for p in out.glob(pattern))
    assert done_before and done_before[-1] < 12288
    assert not (out / "train").exists()
    rerun = pipeline("run", "missions/lime.yaml", *TINY, "train.timesteps=12288", "--force",
                     "--out", str(out))
    assert rerun.returncode == 0, rerun.stderr
    assert f"resuming from checkpoint ckpt-{done_before[-1]:09d}.zip" in rerun.stderr
    assert stages(out)["train"] == "resumed" and stages(out)["twin"] == "cached"
    record = json.loads((out / "train" / "stage.json").read_text())
    assert record["summary"]["metrics"]["resumed_from"] >= done_before[-1]
    kept = sorted(int(p.stem.split("-")[1])
                  for p in (out / "train" / "checkpoints" / "seed-0").glob("ckpt-*.json"))
    assert kept[: len(done_before)] == done_before and kept[-1] == 12288
