"""``pipeline tune``: the search space, override files, ranking, pruning, resume, and a real
two-trial study (PPO on the toy env, the real validate stage) whose override file
``pipeline check`` accepts and which reproduces the best trial's run dir."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from pipeline.cli.app import app
from pipeline.runner import config_hash
from pipeline.tune.overrides import as_overrides, override_args
from pipeline.tune.space import current_value, default_space, search_space
from pipeline.tune.study import STUDY_DB, TRIALS_DIR, run_study
from pipeline.tune.trial import TrialResult, rank_key
from schemas.errors import ConfigError
from schemas.loader import compose, load_mission
from tests.pipeline.tiny import TINY_TRAIN, NoTwin
from tests.pipeline.toy_env import toy_vec_env
from tests.pipeline.tune.stages import STEP_ENV, FakeTrain, train_metrics, write_report

ROOT = Path(__file__).resolve().parents[2]
LIME = ROOT / "missions" / "lime.yaml"
TINY_VALIDATE = [
    "validate.survival_episodes=1", 'validate.survival_duration="0.5 day"',
    "validate.background_episodes=1", 'validate.background_duration="0.5 day"',
    "validate.backgrounds_per_cell=4",
]
#: lime's grid (written in its file) at 6 x 6 points.
SMALL_GRID = ["validate.grids.0.x.points=6", "validate.grids.0.y.points=6"]
#: lime on the toy env: PPO for 512 steps (one checkpoint, at the end), no warm start (the toy is not the
#: twin the teacher flies), and a validate stage cut to seconds.
TINY = [*TINY_TRAIN, "train.timesteps=512", "train.eval_episodes=2", "train.warm_start=null",
        *TINY_VALIDATE, *SMALL_GRID]


def real_stages():
    from pipeline.stages.train import TrainStage
    from pipeline.stages.validate import ValidateStage

    return [NoTwin(), TrainStage(env_factory=toy_vec_env), ValidateStage()]


def test_the_default_space_holds_the_missions_own_values_and_its_reward_weights():
    mission = load_mission(LIME)
    space = {p.key: p for p in default_space(mission)}
    for key in ("train.learning_rate", "train.ent_coef", "train.gamma", "train.n_epochs",
                "train.warm_start.explore"):
        assert space[key].contains(current_value(mission, key)), key
    weights = [k for k in space if k.startswith("reward.terms.")]
    kinds = [mission.reward.terms[int(k.split(".")[2])].kind for k in weights]
    assert weights and "survival" not in kinds  # the anchor is not searched
    assert space["train.lr_schedule"].choices == ("constant", "linear")
    assert space["train.starts.wheels_together"].choices == (0.25, 0.5)  # derived, and more
    assert space["train.n_epochs"].integer


def test_a_declared_space_is_checked_against_the_mission(tmp_path):
    mission = _mission_with_space(tmp_path, "    train.lerning_rate: {low: 1.0e-4, high: 1.0e-3}\n")
    with pytest.raises(ConfigError, match=r"tune\.space\.train\.lerning_rate: names no setting"):
        search_space(load_mission(mission))
    bad = _mission_with_space(tmp_path, "    train.gamma: {low: 0.99, high: 0.9}\n")
    with pytest.raises(ConfigError, match="low must be below high"):
        load_mission(bad)
    log0 = _mission_with_space(tmp_path, "    train.ent_coef: {low: 0, high: 0.1, log: true}\n")
    with pytest.raises(ConfigError, match="log range needs both bounds non-zero"):
        load_mission(log0)


def test_override_values_survive_hydra_and_an_override_file_reads_back(tmp_path):
    twou = ROOT / "missions" / "twou.yaml"
    entries = {
        "train.learning_rate": 1.234e-05,
        "train.episode_duration": "5 day",
        "train.lr_schedule": "linear",
        "train.tensorboard": False,
        "train.reward_scale": None,
        "reward.terms": [{"kind": "survival", "weight": 1.0}, {"kind": "failure", "weight": -3.5}],
    }
    composed = compose(twou, as_overrides(entries))
    for key, value in entries.items():
        node = composed
        for part in key.split("."):
            node = node[part]
        assert node == value, key
    path = tmp_path / "o.yaml"
    path.write_text("# a comment\ntrain.learning_rate: 1.234e-05  # mission: 3e-4\n"
                    "train.episode_duration: 5 day\n")
    mission = load_mission(twou, override_args(path))
    assert mission.train.learning_rate == 1.234e-05
    assert mission.train.episode_duration == 5 * 86400.0
    (tmp_path / "list.yaml").write_text("- train.learning_rate=1e-4\n")
    with pytest.raises(ConfigError, match="list.yaml: expected a mapping of dotted keys"):
        override_args(tmp_path / "list.yaml")
    with pytest.raises(ConfigError, match="missing.yaml: cannot read the override file"):
        override_args(tmp_path / "missing.yaml")


def test_trials_rank_by_the_gate_then_failed_checks_then_survival_then_return():
    def row(n, state="complete", passed=False, failed=3, agent=0.9, rule=0.9, ret=1.0):
        return TrialResult(n, state, {}, gate_passed=passed, failed_checks=failed, checks=9,
                           agent_survival=agent, rule_survival=rule, mean_return=ret)

    rows = [
        row(0, failed=1, agent=1.0, ret=9.0),
        row(1, passed=True, failed=0, agent=0.8),
        row(2, failed=1, agent=0.95, ret=50.0),
        row(3, failed=1, agent=0.95, ret=60.0),
        row(4, state="pruned", passed=None, failed=None, agent=None, ret=None),
        row(5, failed=4, agent=1.0, rule=0.5, ret=99.0),
    ]
    ranked = [r.number for r in sorted(rows, key=rank_key, reverse=True)]
    assert ranked == [1, 0, 3, 2, 5, 4]


def test_two_trials_write_an_override_file_that_pipeline_check_accepts(tmp_path):
    out = tmp_path / "tune"
    notes: list[str] = []
    result = run_study(LIME, TINY, out, trials=2, stages=real_stages(), log=notes.append)
    assert [r.state for r in result.results] == ["complete", "complete"], notes
    assert result.ran == 2 and (out / STUDY_DB).is_file()
    best = result.best
    assert best.screen_checks and best.screen_failed is not None and best.checkpoints == 1
    assert best is result.results[0]
    text = result.override_file.read_text()
    assert f"study {result.study_name}" in text and f"trial {best.number}" in text
    assert ("screen: gate passed" if best.screen_passed else "screen: gate failed") in text
    if best.checks is None:  # the screen failed: never confirmed, never called passing
        assert "does NOT pass: its full validate gate was not run" in text
    # The file holds only what differs from lime.yaml, and it reproduces the best trial.
    args = override_args(result.override_file)
    keys = [a.split("=", 1)[0] for a in args]
    assert "train.timesteps" in keys and "train.n_envs" in keys
    lime = load_mission(LIME)
    tuned = load_mission(LIME, args)
    assert all(current_value(tuned, k) != current_value(lime, k) for k in keys)
    assert config_hash(tuned) == Path(best.run_dir).name
    assert Path(best.run_dir).parent == out / TRIALS_DIR
    checked = CliRunner().invoke(
        app, ["check", str(LIME), "--override", str(result.override_file), "--no-story"]
    )
    assert checked.exit_code == 0, checked.output
    assert "mission 'lime' is valid" in checked.output
    table = json.loads((out / "tune.json").read_text())
    assert len(table["trials"]) == 2 and table["override_file"] == str(result.override_file)

    again = run_study(LIME, TINY, out, trials=2, stages=real_stages())
    assert again.ran == 0 and again.study_name == result.study_name
    assert again.best.number == best.number


# --- stand-in stages: pruning and resume in a fraction of a second per trial ---------------


class FakeValidate:
    """The gate passes for a score above 0.9; every tenth below it fails one more check."""

    name = "validate"
    needs = ("train",)

    def config_key(self, mission):
        return "fake"

    def run(self, ctx):
        score = train_metrics(ctx)["survival_rate"]
        failed = max(0, int((0.9 - score) * 10) + 1) if score < 0.9 else 0
        return write_report(ctx, failed == 0, {f"c{i}": i >= failed for i in range(9)}, score)


def _mission_with_space(tmp_path: Path, space: str, extra: str = "") -> Path:
    missions = tmp_path / "missions"
    if not missions.exists():
        shutil.copytree(ROOT / "missions", missions)
    text = (ROOT / "missions" / "lime.yaml").read_text()
    path = missions / "lime.yaml"
    path.write_text(text + f"\ntune:\n{extra}  space:\n{space}")
    return path


def test_the_median_pruner_stops_trailing_trials_and_a_rerun_resumes_the_study(tmp_path):
    mission = _mission_with_space(
        tmp_path, "    train.learning_rate: {low: 1.0e-6, high: 1.0, log: true}\n",
        extra="  startup_trials: 8\n  prune_after_trials: 2\n  warmup_checkpoints: 1\n",
    )
    stages = [NoTwin(), FakeTrain(), FakeValidate()]
    out = tmp_path / "tune"
    first = run_study(mission, [], out, trials=3, stages=stages)
    assert first.ran == 3
    result = run_study(mission, [], out, trials=10, stages=stages)
    assert result.ran == 7 and len(result.results) == 10  # resumed, not restarted
    states = [r.state for r in result.results]
    pruned = [r for r in result.results if r.state == "pruned"]
    assert pruned, states
    assert all(1 < r.checkpoints < 4 for r in pruned)  # stopped mid-training, after warm-up
    assert states[: states.index("pruned")] == ["complete"] * states.index("pruned")
    trial0 = next(r for r in result.results if r.number == 0)
    assert trial0.values == {"train.learning_rate": 3e-4}  # the mission's own settings first
    done = [r for r in result.results if r.state == "complete"]
    assert result.best.screen_agent == max(r.screen_agent for r in done)  # ranked on the screen
    assert f"trial {result.best.number};" in result.override_file.read_text()


def test_tune_refuses_a_budget_without_a_unit():
    result = CliRunner().invoke(app, ["tune", str(LIME), "--budget", "20"])
    assert result.exit_code == 2
    assert '--budget: expected a time like "20 min"' in result.output


@pytest.mark.slow
def test_trials_run_as_ray_tasks_and_the_driver_prunes_them(tmp_path, monkeypatch):
    pytest.importorskip("ray")
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(filter(None, [str(ROOT),
                                                                    os.environ.get("PYTHONPATH")])))
    monkeypatch.setenv(STEP_ENV, "1.5")
    monkeypatch.setenv("RAY_USAGE_STATS_ENABLED", "0")
    mission = _mission_with_space(
        tmp_path, "    train.learning_rate: {low: 1.0e-6, high: 1.0, log: true}\n",
        extra="  startup_trials: 8\n  prune_after_trials: 2\n  warmup_checkpoints: 1\n",
    )
    notes: list[str] = []
    result = run_study(mission, [], tmp_path / "tune", trials=5, executor="ray",
                       ray_options={"num_cpus": 2}, stages=[NoTwin(), FakeTrain(), FakeValidate()],
                       log=notes.append)
    assert len(result.results) == 5 and result.ran == 5, notes
    assert any("Ray tasks, 2 at a time" in n for n in notes)
    assert {r.state for r in result.results} <= {"complete", "pruned"}, notes
    done = [r for r in result.results if r.state == "complete"]
    assert len(done) >= 2 and all(r.screen_checks == 9 for r in done)  # each screened
    for r in result.results:
        if r.state == "pruned":  # cancelled mid-training: its partial train dir is kept
            assert 1 < r.checkpoints < 4
            assert list(Path(r.run_dir).glob(".train.partial-*"))
    assert result.override_file.is_file()


@pytest.mark.slow
def test_pipeline_tune_on_the_real_twin_then_pipeline_check_accepts_its_file(tmp_path):
    twou = ROOT / "missions" / "twou.yaml"
    tiny = ['episode.duration="1 day"', "train.timesteps=1024", "train.n_envs=4",
            "train.n_steps=128", "train.batch_size=256", "train.n_epochs=1",
            "train.eval_episodes=1", 'train.episode_duration="0.5 day"',
            "train.checkpoint_every_episodes=1", *TINY_VALIDATE]
    out = tmp_path / "tune"
    runner = CliRunner()
    tuned = runner.invoke(app, ["tune", str(twou), *tiny, "--trials", "2", "--out", str(out),
                                "--budget", "30 min"])
    assert tuned.exit_code == 0, tuned.output
    assert "trials, best first" in tuned.output and "override file" in tuned.output
    path = out / "twou.tuned.yaml"
    assert "train.timesteps: 1024" in path.read_text()
    checked = runner.invoke(app, ["check", str(twou), "--override", str(path), "--no-story"])
    assert checked.exit_code == 0, checked.output
