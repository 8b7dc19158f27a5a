"""The train stage's machinery on a toy env: outputs, best choice, seeds, resume after SIGKILL.

The toy env (tests/pipeline/toy_env.py) stands in for the twin so these run in seconds; the
real-twin smoke run lives in test_train_cli.py (slow).
"""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from pipeline.progress import NullProgress
from pipeline.runner import run_pipeline
from pipeline.stages.train import TrainStage
from pipeline.training.checkpoints import checkpoints
from pipeline.training.evaluation import Evaluation, evaluate
from pipeline.training.trained import load_trained
from schemas.errors import StageError
from schemas.loader import load_mission
from tests.pipeline.tiny import TINY_TRAIN, NoTwin
from tests.pipeline.toy_env import toy_vec_env

ROOT = Path(__file__).resolve().parents[3]
TINY = [
    *TINY_TRAIN,
    "train.eval_episodes=3",
    "train.warm_start=null",  # the toy env is not the twin the teacher flies
]


def tiny(lime_path, *extra: str):
    return load_mission(lime_path, [*TINY, *extra])


def train(mission, out: Path, progress=None):
    stages = [NoTwin(), TrainStage(env_factory=toy_vec_env)]
    return run_pipeline(mission, out, stages=stages, progress=progress or NullProgress())


def rows(path: Path) -> list[dict]:
    with path.open() as f:
        return list(csv.DictReader(f))


@pytest.mark.slow
def test_train_writes_the_documented_layout_and_a_loadable_best_policy(lime_path, tmp_path):
    mission = tiny(lime_path, "train.timesteps=768")
    result = train(mission, tmp_path)[1]
    out = tmp_path / "train"
    for rel in ("best/policy.zip", "best/meta.json", "metrics.csv", "evaluation.csv",
                "learning_curve.png", "seeds.csv"):
        assert (out / rel).is_file(), rel
    # 768 steps / 256 per update = 3 updates; 1 episode = 288 steps -> every 2 updates + the end.
    assert [t for t, _ in checkpoints(out / "checkpoints" / "seed-0")] == [512, 768]
    assert [int(r["timesteps"]) for r in rows(out / "metrics.csv")] == [256, 512, 768]
    meta = json.loads((out / "best" / "meta.json").read_text())
    assert meta["action_names"] == ["drift", "charge", "desaturate"]
    assert meta["versions"]["stable_baselines3"] and meta["versions"]["torch"].startswith("2.13")
    assert meta["mission"]["name"] == "lime" and meta["seed"] == 0
    assert meta["chosen"]["survived"].endswith("/3")
    evals = rows(out / "evaluation.csv")
    best = max(evals, key=lambda r: (float(r["survival_rate"]), float(r["mean_return"])))
    assert meta["chosen"]["timesteps"] == int(best["timesteps"])
    assert result.summary["metrics"]["survival_rate"] == float(best["survival_rate"])
    policy = load_trained(out)
    obs = np.zeros((5, policy.obs_spec.size), dtype=np.float32)
    obs[:, policy.obs_spec.index("battery_charge_fraction")] = np.linspace(0, 1, 5)
    probs = policy.probs(obs)
    assert probs.shape == (5, 3) and np.allclose(probs.sum(axis=1), 1.0)
    # the numpy actor used for fast evaluation matches the torch policy
    assert np.allclose(policy.numpy_mlp().probs(obs), probs, atol=1e-5)
    assert np.array_equal(policy.predict(obs), probs.argmax(axis=1))
    with pytest.raises(StageError, match=rf"expected shape \[N, {policy.obs_spec.size}\]"):
        policy.probs(np.zeros((2, 3)))


def test_best_is_chosen_by_survival_first_then_return(tmp_path):
    high_return = Evaluation(10, 7, 50.0, 1.0, 1.0, {}, {})
    survives = Evaluation(10, 9, 1.0, 1.0, 1.0, {}, {})
    tie_better = Evaluation(10, 9, 2.0, 1.0, 1.0, {}, {})
    assert max([high_return, survives], key=Evaluation.rank) is survives
    assert max([survives, tie_better], key=Evaluation.rank) is tie_better


def test_evaluate_counts_failures_and_survivors(lime_path):
    mission = tiny(lime_path)
    spec = mission.observation_spec
    drift = evaluate(lambda o: np.zeros(len(o)), mission, 4, env_factory=toy_vec_env)
    assert drift.survived == 0 and sum(drift.failures.values()) == 4
    assert drift.action_fractions["drift"] == 1.0

    def rule(obs):  # charge when low, desaturate when the wheels are high, else drift
        batt = obs[:, spec.index("battery_charge_fraction")]
        wheel = np.abs(obs[:, spec.feature_slice("wheel_speed_fraction")]).max(axis=1)
        return np.where(batt < 0.3, 1, np.where(wheel > 0.6, 2, 0))

    good = evaluate(rule, mission, 4, env_factory=toy_vec_env)
    assert good.survived == 4 and good.survival_rate == 1.0 and not good.failures
    assert good.mean_survival_s == pytest.approx(86400.0)


def test_several_seeds_report_their_spread(lime_path, tmp_path):
    mission = tiny(lime_path, "train.timesteps=256", "train.seeds=[0,1]")
    summary = train(mission, tmp_path)[1].summary["metrics"]
    seeds = rows(tmp_path / "train" / "seeds.csv")
    assert [s["seed"] for s in seeds] == ["0", "1"]
    rates = [float(s["survival_rate"]) for s in seeds]
    assert summary["seed_survival_min"] == min(rates) and summary["seed_survival_max"] == max(rates)
    assert {r["seed"] for r in rows(tmp_path / "train" / "metrics.csv")} == {"0", "1"}


def test_training_starts_move_only_the_learners_initial_conditions(lime_path):
    from pipeline.training.starts import training_mission
    from twin.core import TwinCore

    mission = tiny(lime_path, "train.starts.battery_charge={low:0.05,high:0.1}",
                   "train.starts.wheel_speed_fraction={low:0.8,high:0.9}",
                   "train.starts.max_body_rate=6 deg/s",
                   "train.starts.wheels_together=0")  # each wheel on its own (twin.starts)
    learner = training_mission(mission)
    core = TwinCore(learner, 64)
    core.reset(np.arange(64))
    soc = core.engine.state.charge_J / core.plant.capacity_J
    frac = core.engine.state.wheel_speeds / core.plant.wheel_max_speed
    assert soc.min() >= 0.05 - 1e-12 and soc.max() <= 0.1 + 1e-12
    assert frac.min() >= 0.8 - 1e-12 and frac.max() <= 0.9 + 1e-12
    rates = np.degrees(np.abs(core.engine.state.omega_B))
    assert rates.max() <= 6.0 + 1e-9 and rates.max() > 3.0  # 192 draws: the range is used
    # the mission itself (held-out evaluation, validate) keeps its own initial conditions
    assert mission.battery.initial_charge.low == 0.75
    assert mission.episode.initial.wheel_speed_fraction.high == 0.3
    assert mission.episode.initial.max_body_rate < 0.01
    plain = tiny(lime_path, "train.starts.battery_charge=null",
                 "train.starts.wheel_speed_fraction=null", "train.starts.max_body_rate=null",
                 "train.starts.wheels_together=null")
    assert training_mission(plain) == plain


@pytest.mark.parametrize(("override", "message"), [
    ("train.starts.battery_charge={low:-0.1,high:0.5}", r"within \[0, 1\]"),
    ("train.starts.wheel_speed_fraction={low:-1.0,high:0.5}", r"strictly within \(-1, 1\)"),
])
def test_training_starts_out_of_range_are_refused(lime_path, override, message):
    from schemas.errors import ConfigError

    with pytest.raises(ConfigError, match=message):
        tiny(lime_path, override)


def test_tensorboard_without_the_package_is_a_clear_error(lime_path, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "tensorboard", None)
    mission = tiny(lime_path, "train.timesteps=256", "train.tensorboard=true")
    with pytest.raises(StageError, match=r"train.tensorboard: true needs the tensorboard package"):
        train(mission, tmp_path)


KILLED_RUN = """
import sys
from pathlib import Path
sys.path.insert(0, {root!r})
from schemas.loader import load_mission
from tests.pipeline.stages.test_train import train, TINY
mission = load_mission({mission!r}, [*TINY, "train.timesteps=20480"])
train(mission, Path({out!r}))
"""


@pytest.mark.slow
def test_sigkill_mid_training_then_rerun_continues_from_the_last_checkpoint(lime_path, tmp_path):
    script = KILLED_RUN.format(root=str(ROOT), mission=str(lime_path), out=str(tmp_path))
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-c", script], env=env, stderr=subprocess.PIPE)
    partial_glob = ".train.partial-*/checkpoints/seed-0/ckpt-*.json"
    deadline = time.time() + 120
    while time.time() < deadline and len(list(tmp_path.glob(partial_glob))) < 2:
        if proc.poll() is not None:
            pytest.fail(f"training ended before it was killed: {proc.stderr.read().decode()}")
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL
    assert not (tmp_path / "train").exists()  # nothing passes for finished
    seed_dir = next(tmp_path.glob(".train.partial-*")) / "checkpoints" / "seed-0"
    before = [t for t, _ in checkpoints(seed_dir)]
    assert before and before[-1] < 20480
    progress = NullProgress()
    result = train(load_mission(lime_path, [*TINY, "train.timesteps=20480"]), tmp_path, progress)[1]
    assert result.status == "resumed"
    assert result.summary["metrics"]["resumed_from"] >= before[-1]
    assert any(f"resuming from checkpoint ckpt-{before[-1]:09d}.zip" in line
               for line in progress.lines)
    after = [t for t, _ in checkpoints(tmp_path / "train" / "checkpoints" / "seed-0")]
    assert after[: len(before)] == before and after[-1] == 20480
    steps = [int(r["timesteps"]) for r in rows(tmp_path / "train" / "metrics.csv")]
    assert steps == sorted(set(steps)) and steps[-1] == 20480  # no duplicated or lost updates
    assert steps == list(range(256, 20480 + 1, 256))
