"""End to end: `pipeline run` (tiny budget, --force) -> bundle -> verify, replay, UDP closed loop."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.pipeline.tiny import SHORT_DOWNLINK_TRAINING, SMALL_WARM_START

ROOT = Path(__file__).resolve().parents[2]
BIN = Path(sys.executable).parent
TINY = [
    'episode.duration="1 day"', "train.timesteps=2048", "train.n_envs=4", "train.n_steps=256",
    "train.batch_size=256", "train.eval_episodes=1", 'train.episode_duration="0.5 day"',
    "validate.survival_episodes=1", 'validate.survival_duration="0.5 day"',
    "validate.background_episodes=1", 'validate.background_duration="0.5 day"',
    "validate.backgrounds_per_cell=4",
    *SMALL_WARM_START,
    *SHORT_DOWNLINK_TRAINING,
]


def cli(*args: str, timeout: float = 1200) -> subprocess.CompletedProcess:
    proc = subprocess.run(list(args), capture_output=True, text=True, cwd=ROOT, timeout=timeout)
    assert proc.returncode == 0, f"{args[:2]} failed:\n{proc.stdout[-2000:]}\n{proc.stderr[-2000:]}"
    return proc


@pytest.mark.slow
def test_a_bundle_from_pipeline_run_serves_a_replay_and_a_udp_stream(tmp_path, monkeypatch):
    monkeypatch.setenv("CUBESAT_UPDATE_KEY_DIR", str(tmp_path / "keys"))
    run = tmp_path / "run"
    cli(str(BIN / "pipeline"), "run", "missions/lime.yaml", *TINY, "--out", str(run), "--force")
    archive = run / "bundle" / "lime-bundle.tar.zst"
    verified = cli(str(BIN / "flight-bundle"), "verify", str(archive))
    assert "files verified (sha256)" in verified.stdout
    manifest = json.loads((run / "bundle" / "bundle" / "manifest.json").read_text())
    assert manifest["forced"] is (manifest["validation"]["passed"] is False)

    telemetry = tmp_path / "lime.csv"
    cli(str(BIN / "pipeline"), "telemetry", "missions/lime.yaml", 'episode.duration="1 day"',
        "--out", str(telemetry), "--days", "0.25")
    served = cli(str(BIN / "flight-bundle"), "serve", str(archive), "--telemetry", str(telemetry),
                 "--outbox", str(tmp_path / "out"))
    stats = json.loads(served.stdout.strip().splitlines()[-1])
    assert stats["cycles"] == len(telemetry.read_text().splitlines()) - 1
    assert stats["recommendations"] >= stats["cycles"] - 1  # a failure's last state may be refused
    assert any((tmp_path / "out").iterdir())

    emulated = cli(str(BIN / "pipeline"), "emulate", "missions/lime.yaml",
                   'episode.duration="1 day"', "--bundle", str(archive), "--days", "0.25",
                   "--work", str(tmp_path / "emu"))
    assert "closed loop matches in-process survival" in emulated.stdout
