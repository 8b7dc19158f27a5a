"""The screen ranks trials, only a confirmed trial's full validate gate may pass, and the
override file says both verdicts (stand-in train and validate stages: a second per trial)."""

from __future__ import annotations

import json
import shutil
import statistics
from pathlib import Path

import pytest

from pipeline.tune.screen import SCREEN_STAGE, screened
from pipeline.tune.study import TRIALS_DIR, Study, run_study
from schemas.loader import load_mission
from schemas.tune_settings import ScreenSettings
from tests.pipeline.tiny import NoTwin
from tests.pipeline.tune.stages import FakeTrain, train_metrics, write_report

ROOT = Path(__file__).resolve().parents[3]
#: The learning rates the stand-ins score best (1e-3 scores 1, 1.2e-3 about 0.97).
BEST, NEXT, POOR = 1e-3, 1.2e-3, 1e-5


class FakeValidate:
    """Passes above a score of 0.9; the full validate (the mission's own survival episodes)
    fails the trials whose learning rate is in ``full_fails``; records the episodes it flew."""

    name = "validate"
    needs = ("train",)

    def __init__(self, full_fails=()):
        self.full_fails = set(full_fails)

    def config_key(self, mission):
        return mission.validate_

    def run(self, ctx):
        metrics = train_metrics(ctx)
        score, lr = metrics["survival_rate"], metrics.get("lr")
        v = ctx.mission.validate_
        full = v.survival_episodes == 20
        passed = score > 0.9 and not (full and lr in self.full_fails)
        return write_report(ctx, passed, {f"c{i}": passed or i > 0 for i in range(9)}, score,
                            episodes=[v.survival_episodes, v.survival_duration])


def _mission(tmp_path: Path, confirm: int) -> Path:
    missions = tmp_path / "missions"
    shutil.copytree(ROOT / "missions", missions)
    path = missions / "lime.yaml"
    path.write_text((ROOT / "missions" / "lime.yaml").read_text() + f"""
tune:
  confirm: {confirm}
  screen: {{survival_episodes: 4, survival_duration: "10 day"}}
  space:
    train.learning_rate: {{choices: [{BEST}, {NEXT}, {POOR}, 3.0e-4]}}
""")
    return path


def _study(mission: Path, out: Path, order: list[float]) -> None:
    """Open the study and queue its trials in this order (after trial 0, the mission's own)."""
    study = Study(mission, [], out)
    for lr in order:
        study.study.enqueue_trial({"train.learning_rate": lr})


def _run(mission, out, validate, trials=4):
    train = FakeTrain(checkpoints=2, width=1, rising=False)
    return run_study(mission, [], out, trials=trials, stages=[NoTwin(), train, validate])


def test_the_screen_is_the_gate_on_fewer_shorter_survival_episodes(lime_path):
    lime = load_mission(lime_path)
    cut = screened(lime, ScreenSettings(survival_episodes=6, survival_duration="30 day"))
    v, s = lime.validate_, cut.validate_
    assert (s.survival_episodes, s.survival_duration) == (6, 30 * 86400.0)
    assert v.survival_episodes > 6 and (v.survival_duration or lime.episode.duration) > s.survival_duration
    for same in ("grids", "sanity_cases", "monotone", "min_action_change", "engines",
                 "randomized_min_difference", "survival_margin", "backgrounds_per_cell"):
        assert getattr(s, same) == getattr(v, same), same
    longer = screened(lime, ScreenSettings(survival_episodes=500, survival_duration="100 year"))
    assert longer.validate_.survival_episodes == v.survival_episodes  # never more than the gate
    assert longer.validate_.survival_duration == (v.survival_duration or lime.episode.duration)


def test_trials_rank_on_the_screen_and_only_the_confirmed_trials_full_gate_passes(tmp_path):
    mission, out = _mission(tmp_path, confirm=1), tmp_path / "tune"
    _study(mission, out, [NEXT, BEST, POOR])
    result = _run(mission, out, FakeValidate())
    by_lr = {r.values["train.learning_rate"]: r for r in result.results}
    best, nxt = by_lr[BEST], by_lr[NEXT]
    assert best.screen_passed and nxt.screen_passed and not by_lr[POOR].screen_passed
    assert result.confirmed == [best.number] and result.best is best
    assert best.gate_passed is True and best.checks == 9
    assert nxt.gate_passed is None and nxt.checks is None  # screened only, never called passing
    assert [r.number for r in result.results][:2] == [best.number, nxt.number]
    for r in result.results:
        run = Path(r.run_dir)
        assert run.parent == out / TRIALS_DIR
        screen = json.loads((run / SCREEN_STAGE / "report.json").read_text())
        assert screen["episodes"] == [4, 10 * 86400.0]
        assert (run / "validate").is_dir() == (r is best)
    full = json.loads((Path(best.run_dir) / "validate" / "report.json").read_text())
    assert full["episodes"][0] == 20
    text = result.override_file.read_text()
    assert f"trial {best.number}; PASSES the full validate gate" in text
    assert "screen: gate passed" in text and "full: gate passed" in text
    table = json.loads((out / "tune.json").read_text())["trials"]
    assert table[0]["screen_passed"] and table[0]["gate_passed"]

    # The budget keeps a full validate per trial to confirm: the screens' median, scaled.
    lime = load_mission(mission)
    days = lime.validate_.survival_duration or lime.episode.duration
    median = statistics.median(r.screen_s for r in result.results if r.screen_s)
    study = Study(mission, [], out)
    assert study.full_validate_s() == pytest.approx(median * 20 * days / (4 * 10 * 86400.0))
    assert [r.number for r in study.to_confirm()] == [best.number]

    again = _run(mission, out, FakeValidate())  # resumed: the confirmation is cached
    assert again.ran == 0 and again.confirmed == [best.number] and again.best.cached


def test_a_screen_passing_trial_whose_full_gate_fails_is_not_written_as_passing(tmp_path):
    mission, out = _mission(tmp_path, confirm=1), tmp_path / "tune"
    _study(mission, out, [BEST, NEXT])
    result = _run(mission, out, FakeValidate(full_fails={BEST}), trials=3)
    best = result.best
    assert best.values["train.learning_rate"] == BEST and best.screen_passed
    assert best.gate_passed is False and best.failed_checks == 1
    text = result.override_file.read_text()
    assert "does NOT pass: its full validate gate failed" in text
    assert "screen: gate passed" in text and "full: gate failed (1 of 9 checks)" in text
    assert "PASSES" not in text

    # Confirming two: the runner-up's full gate passes, and it ranks above the screen's best.
    mission2, out2 = _mission(tmp_path / "two", confirm=2), tmp_path / "tune2"
    _study(mission2, out2, [BEST, NEXT])
    result = _run(mission2, out2, FakeValidate(full_fails={BEST}), trials=3)
    assert len(result.confirmed) == 2
    assert result.best.values["train.learning_rate"] == NEXT and result.best.gate_passed
    assert "PASSES the full validate gate" in result.override_file.read_text()
    screen_best = next(r for r in result.results if r.values["train.learning_rate"] == BEST)
    assert screen_best.gate_passed is False and result.results[1] is screen_best
