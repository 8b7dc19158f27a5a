"""Sweeps: expansion (command line, in-file lists, several files, seeds), the table, the best trial.

The stages here are small stand-ins with the real contract (the train one is resumable and
checkpoints every step), so these run in well under a second each; the Ray tests in
test_ray.py reuse them, and run the real twin and train stages too.
"""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from pipeline.cli.sweep import split_missions, storage_root, wants_sweep
from pipeline.rundir import write_json_atomic
from pipeline.sweep.driver import run_sweep
from pipeline.sweep.executors import LocalExecutor, make_executor
from pipeline.sweep.expand import expand, file_axes, split_overrides
from pipeline.sweep.table import TABLE_CSV, TABLE_JSON
from schemas.errors import ConfigError, StageError
from schemas.loader import compose

ROOT = Path(__file__).resolve().parents[3]
#: [s] Sleep per fake training step (the Ray kill test sets it to leave time to kill).
STEP_ENV = "FAKE_TRAIN_STEP_S"


class FakeTwin:
    name = "twin"
    needs = ()

    def config_key(self, mission):
        return mission.twin

    def run(self, ctx):
        (ctx.out_dir / "twin.json").write_text(json.dumps({"mission": ctx.mission.name}))
        return {"metrics": {}}


class FakeTrain:
    """Resumable: one checkpoint per step; a rerun continues after the last one."""

    name = "train"
    needs = ("twin",)
    resumable = True

    def config_key(self, mission):
        return mission.train

    def run(self, ctx):
        t = ctx.mission.train
        if t.learning_rate > 0.5:
            raise StageError("train: learning_rate: diverged (test stand-in)")
        ck = ctx.out_dir / "checkpoints"
        ck.mkdir(exist_ok=True)
        done = sorted(int(p.stem.split("-")[1]) for p in ck.glob("ckpt-*.json"))
        start = done[-1] if done else 0
        with (ctx.out_dir / "starts.txt").open("a") as f:
            f.write(f"{start}\n")
        delay = float(os.environ.get(STEP_ENV, "0"))
        for step in range(start + 1, t.timesteps + 1):
            time.sleep(delay)
            write_json_atomic(ck / f"ckpt-{step:06d}.json", {"step": step, "pid": os.getpid()})
        score = 1 - abs(math.log10(t.learning_rate) + 3.5) / 10  # best at lr = 10**-3.5
        return {
            "metrics": {
                "survival_rate": round(score, 4),
                "mean_return": 100 * score + t.seeds[0],
                "resumed_from": start,
            }
        }


class FakeValidate:
    name = "validate"
    needs = ("train",)

    def config_key(self, mission):
        return mission.validate_

    def run(self, ctx):
        train = json.loads((ctx.inputs["train"] / "stage.json").read_text())
        good = train["summary"]["metrics"]["survival_rate"] > 0.9
        checks = {"sanity:a": True, "sanity:b": True, "survival": good, "monotone": False}
        return {"metrics": {"gate": "passed" if good else "FAILED"},
                "gate": {"passed": good, "checks": checks}}


class FakeBundle:
    name = "bundle"
    needs = ("validate",)

    def config_key(self, mission):
        return mission.bundle

    def run(self, ctx):
        (ctx.out_dir / "manifest.json").write_text("{}")
        return {"artifacts": {"manifest": "manifest.json"}}


def fake_stages():
    return [FakeTwin(), FakeTrain(), FakeValidate(), FakeBundle()]


def mission_dir(tmp_path: Path, train_text: str = "", name: str = "lime") -> Path:
    """A copy of missions/ with lime's train section replaced (and a second mission)."""
    out = tmp_path / "missions"
    if not out.exists():
        shutil.copytree(ROOT / "missions", out)
    text = (ROOT / "missions" / "lime.yaml").read_text()
    head, _, _ = text.partition("\ntrain:\n")
    train = train_text or "  timesteps: 3\n  seeds: [0]\n"
    (out / f"{name}.yaml").write_text(
        head.replace("name: lime", f"name: {name}") + "\ntrain:\n" + train
    )
    return out / f"{name}.yaml"


def test_command_line_lists_file_lists_and_seeds_multiply(tmp_path):
    path = mission_dir(tmp_path, "  timesteps: 3\n  gamma: [0.9, 0.99]\n  seeds: [0, 1]\n")
    trials = expand([path], ["train.learning_rate=1e-4,3e-4", 'battery.capacity="10 W*h"'])
    assert len(trials) == 2 * 2 * 2
    got = [(t.settings["train.learning_rate"], t.settings["train.gamma"],
            t.settings["train.seeds"]) for t in trials]
    assert got == [(lr, g, s) for lr in (1e-4, 3e-4) for g in (0.9, 0.99) for s in (0, 1)]
    for t in trials:
        assert t.mission.train.learning_rate == t.settings["train.learning_rate"]
        assert t.mission.train.gamma == t.settings["train.gamma"]
        assert t.mission.train.seeds == (t.settings["train.seeds"],)
        assert t.mission.battery.capacity == pytest.approx(10 * 3600.0)  # [J] 10 W*h
        assert t.composed["train"]["seeds"] == [t.settings["train.seeds"]]
    assert len({t.trial_id for t in trials}) == len(trials)
    assert trials[0].trial_id.startswith("000-lime-")


def test_lists_only_sweep_where_one_value_is_expected(tmp_path):
    path = mission_dir(
        tmp_path, '  timesteps: 3\n  net_arch: [32, 32]\n  seeds: [0, 1]\n'
        '  episode_duration: ["1 day", "2 day"]\n'
    )
    axes = dict(file_axes(compose(path)))
    # seeds, net_arch, dimensions "[..] m", soc_curve, solar panel normals are lists already
    assert axes == {"train.episode_duration": ["1 day", "2 day"]}
    trials = expand([path])
    assert [t.mission.train.episode_duration for t in trials] == [86400.0, 86400.0,
                                                                   172800.0, 172800.0]
    assert all(t.mission.train.net_arch == (32, 32) for t in trials)


def test_a_list_inside_a_list_of_models_is_an_axis(tmp_path):
    path = mission_dir(tmp_path)
    text = path.read_text().replace('max_dipole: "0.2 A*m**2"', 'max_dipole: ["0.1 A*m**2", '
                                    '"0.2 A*m**2"]', 1)
    path.write_text(text)
    assert [k for k, _ in file_axes(compose(path))] == ["magnetorquers.0.max_dipole"]
    assert [t.mission.magnetorquers[0].max_dipole for t in expand([path])] == [0.1, 0.2]


def test_several_mission_files_and_no_seed_split_for_one_seed(tmp_path):
    lime = mission_dir(tmp_path)
    other = mission_dir(tmp_path, name="lime2")
    trials = expand([lime, other])
    assert [t.mission.name for t in trials] == ["lime", "lime2"]
    assert [t.settings for t in trials] == [{"mission": str(lime)}, {"mission": str(other)}]


def test_bad_trial_values_are_all_reported_with_their_settings(tmp_path):
    path = mission_dir(tmp_path)
    with pytest.raises(ConfigError) as info:
        expand([path], ["train.gamma=0.5,1.5,2.0"])
    problems = [str(p) for p in info.value.problems]
    assert len(problems) == 2
    assert "train.gamma=1.5" in problems[0] and "train.gamma" in problems[0]
    assert "less than or equal to 1" in problems[0]
    assert "train.gamma=2.0" in problems[1]


def test_split_overrides_keeps_list_values_and_quotes():
    plain, sweeps = split_overrides(
        ["train.seeds=[0,1,2]", 'battery.capacity="10 W*h","20 W*h"', "train.n_envs=2"]
    )
    assert plain == ["train.seeds=[0,1,2]", "train.n_envs=2"]
    assert sweeps == [("battery.capacity",
                       ['battery.capacity="10 W*h"', 'battery.capacity="20 W*h"'])]


def test_empty_file_list_is_an_error(tmp_path):
    path = mission_dir(tmp_path, "  timesteps: 3\n  gamma: []\n")
    with pytest.raises(ConfigError, match="train.gamma: expected one value or a list"):
        expand([path])


def test_local_sweep_writes_the_table_and_finishes_the_best(tmp_path):
    path = mission_dir(tmp_path, "  timesteps: 3\n  seeds: [0, 1]\n")
    trials = expand([path], ["train.learning_rate=1e-4,3e-4,10.0"])
    notes: list[str] = []
    result = run_sweep(trials, LocalExecutor(), tmp_path / "sweep", log=notes.append,
                       stages=fake_stages())
    rows = {r.trial_id: r for r in result.rows}
    assert len(rows) == 6
    failed = [r for r in result.rows if r.status == "failed"]
    assert len(failed) == 2 and all("diverged" in r.error for r in failed)
    # lr 3e-4 is nearest 10**-3.5; seed 1 adds 1 to the return
    assert result.best.settings == {"train.learning_rate": 3e-4, "train.seeds": 1}
    assert result.best.survival_rate == pytest.approx(1 - abs(math.log10(3e-4) + 3.5) / 10, abs=1e-4)
    assert result.best.validation_pass_rate == pytest.approx(3 / 4)
    assert [r.validation_pass_rate for r in result.rows if not r.best] == [None] * 5
    best_dir = Path(result.best.run_dir)
    assert (best_dir / "bundle" / "manifest.json").exists()
    assert not (Path(result.rows[0].run_dir) / "validate").exists()
    assert (tmp_path / "sweep" / "best").resolve() == best_dir.resolve()
    with (tmp_path / "sweep" / TABLE_CSV).open() as f:
        table = list(csv.DictReader(f))
    assert [r["trial_id"] for r in table] == [t.trial_id for t in trials]
    assert table[3]["best"] == "True" and table[3]["validation_pass_rate"] == "0.75"
    assert table[3]["train.learning_rate"] == "0.0003" and table[3]["train.seeds"] == "1"
    assert float(table[0]["survival_rate"]) == pytest.approx(0.95)
    assert table[4]["status"] == "failed" and table[4]["survival_rate"] == ""
    saved = json.loads((tmp_path / "sweep" / TABLE_JSON).read_text())
    assert saved["executor"] == {"kind": "local"} and len(saved["trials"]) == 6
    assert any("diverged" in n for n in notes)
    # A rerun finds every finished trial cached and retries only what failed.
    again = run_sweep(trials, LocalExecutor(), tmp_path / "sweep", stages=fake_stages())
    train_status = [r.train_status for r in again.rows]
    assert train_status[:4] == ["cached"] * 4
    assert [r.attempts for r in again.rows] == [1] * 6  # attempts count per sweep run


def test_a_sweep_with_no_finished_trial_fails_after_saving_the_table(tmp_path):
    path = mission_dir(tmp_path)
    trials = expand([path], ["train.learning_rate=5.0,10.0"])
    with pytest.raises(StageError, match="none of 2 trials finished"):
        run_sweep(trials, LocalExecutor(), tmp_path / "sweep", stages=fake_stages())
    assert (tmp_path / "sweep" / TABLE_CSV).exists()


def test_cli_argument_splitting_and_sweep_detection(tmp_path):
    path = mission_dir(tmp_path)
    missions, overrides = split_missions(path, ["missions/sixu.yaml", "train.timesteps=5"])
    assert missions == [path, Path("missions/sixu.yaml")] and overrides == ["train.timesteps=5"]
    none = {"address": None, "cpus_per_trial": None, "max_retries": None}
    assert not wants_sweep([path], ["train.seeds=[0,1]"], "local", none)
    assert wants_sweep([path], ["train.gamma=0.9,0.99"], "local", none)
    assert wants_sweep([path, path], [], "local", none)
    with pytest.raises(ConfigError, match="--address need --executor ray"):
        wants_sweep([path], [], "local", {**none, "address": "127.0.0.1:6379"})
    with pytest.raises(ConfigError, match="expected one of local, ray, got 'slurm'"):
        wants_sweep([path], [], "slurm", none)


def test_storage_must_be_a_directory_not_a_uri(tmp_path):
    assert storage_root(tmp_path / "shared") == tmp_path / "shared"
    assert storage_root(None) == Path("runs").absolute()
    with pytest.raises(ConfigError, match="mount it on every node"):
        storage_root("s3://bucket/runs")


def test_ray_executor_without_ray_says_how_to_install(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` now fails as if not installed
    with pytest.raises(ConfigError, match=r"pip install -e '\.\[ray\]'"):
        make_executor("ray")


def test_cli_sweep_prints_the_table(tmp_path, monkeypatch):
    from pipeline.cli.app import app

    path = mission_dir(tmp_path, "  timesteps: 2\n  learning_rate: [1.0e-4, 3.0e-4]\n")
    monkeypatch.setattr("pipeline.sweep.executors.worker.trial_stages", _fake_split)
    result = CliRunner().invoke(app, ["run", str(path), "--out", str(tmp_path / "sw")])
    assert result.exit_code == 0, result.output
    assert "sweep of 2 trials on local" in result.output
    assert "best trial 001-" in result.output and "0.9977" in result.output
    assert (tmp_path / "sw" / TABLE_CSV).exists()
    bad = CliRunner().invoke(app, ["run", str(path), "--storage", "s3://b/x"])
    assert bad.exit_code == 2 and "mount it on every node" in bad.output


def _fake_split(stages=None, last=None):
    all_ = fake_stages()
    return all_, all_[:2], all_[2:]


def test_a_worker_validates_the_mission_with_its_own_schema(tmp_path):
    import copy
    import dataclasses

    from pipeline.sweep.executors import run_trial

    (trial,) = expand([mission_dir(tmp_path)])
    composed = copy.deepcopy(trial.composed)
    composed["train"]["gamma"] = 5.0  # what a node whose schema disagrees would see
    skewed = dataclasses.replace(trial, composed=composed)
    outcome = run_trial(skewed, tmp_path / "trials", fake_stages()[:2])
    assert outcome.status == "failed"
    assert f"trial {trial.trial_id}, on this node" in outcome.error
    assert "train.gamma" in outcome.error
    assert run_trial(trial, tmp_path / "trials", fake_stages()[:2]).status == "done"
