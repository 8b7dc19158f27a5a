"""The stage runner with tiny fake stages: caching, reruns, atomic outputs, selection, errors."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from pipeline.progress import NullProgress
from pipeline.rundir import RunDir, canonical, dir_digest, stage_key
from pipeline.runner import default_run_dir, run_pipeline
from pipeline.stages.base import Stage, StageContext
from schemas.errors import StageError


@dataclass
class FakeStage:
    """Writes one file derived from its config part and its inputs; counts its runs."""

    name: str
    needs: tuple[str, ...]
    section: str
    calls: list[str] = field(default_factory=list)
    boom: bool = False
    resumable: bool = False
    leftovers: list[bool] = field(default_factory=list)

    def config_key(self, mission: Any) -> Any:
        return getattr(mission, self.section)

    def run(self, ctx: StageContext) -> dict[str, Any]:
        self.calls.append(self.name)
        self.leftovers.append((ctx.out_dir / "half.txt").exists())
        upstream = {n: (p / "out.txt").read_text() for n, p in ctx.inputs.items()}
        (ctx.out_dir / "half.txt").write_text("started")
        if self.boom:
            raise RuntimeError("disk on fire")
        text = json.dumps({"me": self.name, "cfg": canonical(self.config_key(ctx.mission)),
                           "up": upstream}, sort_keys=True)
        (ctx.out_dir / "out.txt").write_text(text)
        return {"artifacts": {"out": "out.txt"}, "metrics": {"n_up": len(upstream)}}


def make_stages() -> list[FakeStage]:
    return [
        FakeStage("twin", (), "twin"),
        FakeStage("train", ("twin",), "train"),
        FakeStage("validate", ("train",), "validate_"),
    ]


def calls(stages: list[FakeStage]) -> list[str]:
    return [c for s in stages for c in s.calls]


def test_first_run_runs_all_then_nothing_changed_skips_all(lime, tmp_path):
    stages = make_stages()
    progress = NullProgress()
    first = run_pipeline(lime, tmp_path, stages=stages, progress=progress)
    assert [r.status for r in first] == ["ran", "ran", "ran"]
    assert calls(stages) == ["twin", "train", "validate"]
    second = run_pipeline(lime, tmp_path, stages=stages, progress=progress)
    assert [r.status for r in second] == ["cached", "cached", "cached"]
    assert calls(stages) == ["twin", "train", "validate"]  # nothing ran again
    assert any("twin: up to date" in line and "skipped" in line for line in progress.lines)
    assert (tmp_path / "train" / "out.txt").is_file()
    record = json.loads((tmp_path / "train" / "stage.json").read_text())
    assert record["key"] == first[1].key
    assert record["summary"]["metrics"] == {"n_up": 1}


def test_changing_a_train_setting_reruns_train_and_after_not_twin(lime, tmp_path):
    stages = make_stages()
    run_pipeline(lime, tmp_path, stages=stages)
    changed = lime.model_copy(update={"train": lime.train.model_copy(update={"gamma": 0.95})})
    results = run_pipeline(changed, tmp_path, stages=stages)
    assert [r.status for r in results] == ["cached", "ran", "ran"]
    assert sorted(calls(stages)) == sorted(["twin", "train", "validate", "train", "validate"])
    assert '"gamma": 0.95' in (tmp_path / "train" / "out.txt").read_text()


def test_default_run_dir_is_stable_and_reuses_a_sibling_twin(lime, tmp_path):
    stages = make_stages()
    dir_a = default_run_dir(lime, tmp_path)
    assert dir_a == default_run_dir(lime, tmp_path)
    assert dir_a.parent == tmp_path / "lime"
    run_pipeline(lime, dir_a, stages=stages)
    changed = lime.model_copy(update={"train": lime.train.model_copy(update={"n_epochs": 3})})
    dir_b = default_run_dir(changed, tmp_path)
    assert dir_b != dir_a
    results = run_pipeline(changed, dir_b, stages=stages, reuse_siblings=True)
    assert [r.status for r in results] == ["reused", "ran", "ran"]
    assert calls(stages).count("twin") == 1
    assert (dir_b / "twin" / "out.txt").read_text() == (dir_a / "twin" / "out.txt").read_text()


def test_a_failing_stage_leaves_no_output_that_a_later_run_takes_as_finished(lime, tmp_path):
    stages = make_stages()
    stages[1].boom = True
    with pytest.raises(StageError, match=r"stage train failed: RuntimeError: disk on fire"):
        run_pipeline(lime, tmp_path, stages=stages)
    assert (tmp_path / "twin" / "stage.json").is_file()
    assert not (tmp_path / "train").exists()
    partials = list(tmp_path.glob(".train.partial-*"))
    assert len(partials) == 1 and (partials[0] / "half.txt").is_file()
    stages[1].boom = False
    results = run_pipeline(lime, tmp_path, stages=stages)
    assert [r.status for r in results] == ["cached", "ran", "ran"]
    # A non-resumable stage starts from an empty dir: the half-written file is gone.
    assert stages[1].leftovers == [False, False]
    assert not list(tmp_path.glob(".train.partial-*"))


def test_a_failed_rerun_keeps_the_previous_finished_output(lime, tmp_path):
    stages = make_stages()
    run_pipeline(lime, tmp_path, stages=stages)
    before = (tmp_path / "train" / "out.txt").read_text()
    changed = lime.model_copy(update={"train": lime.train.model_copy(update={"gamma": 0.9})})
    stages[1].boom = True
    with pytest.raises(StageError, match="stage train failed"):
        run_pipeline(changed, tmp_path, stages=stages)
    assert (tmp_path / "train" / "out.txt").read_text() == before
    # ...but it is not mistaken for the changed config's output:
    stages[1].boom = False
    results = run_pipeline(changed, tmp_path, stages=stages)
    assert results[1].status == "ran"


def test_resumable_stage_gets_its_partial_dir_back(lime, tmp_path):
    stages = make_stages()
    stages[1].resumable = True
    stages[1].boom = True
    with pytest.raises(StageError, match="continues from its checkpoints"):
        run_pipeline(lime, tmp_path, stages=stages)
    stages[1].boom = False
    results = run_pipeline(lime, tmp_path, stages=stages)
    assert results[1].status == "resumed"
    assert stages[1].leftovers == [False, True]
    assert (tmp_path / "train" / "half.txt").read_text() == "started"


def test_only_and_from_rerun_the_named_stages(lime, tmp_path):
    stages = make_stages()
    run_pipeline(lime, tmp_path, stages=stages)
    results = run_pipeline(lime, tmp_path, stages=stages, only="train")
    # train's bytes are identical, so validate's key still matches and it remains usable:
    assert [r.status for r in results] == ["cached", "ran", "cached"]
    assert calls(stages) == ["twin", "train", "train", "validate"]
    results = run_pipeline(lime, tmp_path, stages=stages, from_="train")
    assert [r.status for r in results] == ["cached", "ran", "ran"]
    changed = lime.model_copy(update={"train": lime.train.model_copy(update={"gamma": 0.9})})
    results = run_pipeline(changed, tmp_path, stages=stages, only="train")
    assert [r.status for r in results] == ["cached", "ran", "skipped"]  # validate is stale now


def test_only_a_stage_whose_upstream_is_not_finished_says_how_to_fix_it(lime, tmp_path):
    stages = make_stages()
    with pytest.raises(StageError, match=r"stage train: needs twin, which is not finished.*--from twin"):
        run_pipeline(lime, tmp_path, stages=stages, only="train")


def test_unknown_stage_name_gets_a_did_you_mean(lime, tmp_path):
    with pytest.raises(StageError, match=r"--only: no stage 'trian' \(did you mean 'train'\?\)"):
        run_pipeline(lime, tmp_path, stages=make_stages(), only="trian")
    with pytest.raises(StageError, match="give one of them"):
        run_pipeline(lime, tmp_path, stages=make_stages(), only="twin", from_="train")


def test_a_stage_whose_upstream_is_not_built_is_skipped(lime, tmp_path):
    stages = [FakeStage("twin", (), "twin"), FakeStage("bundle", ("validate",), "bundle")]
    results = run_pipeline(lime, tmp_path, stages=stages)
    assert [r.status for r in results] == ["ran", "skipped"]
    assert results[1].note == "needs validate"


def test_run_dir_holds_the_resolved_mission_and_a_run_record(lime, tmp_path):
    run_pipeline(lime, tmp_path, stages=make_stages(), composed={"name": "lime"})
    assert json.loads((tmp_path / "mission.json").read_text())["name"] == "lime"
    assert "name: lime" in (tmp_path / "mission.yaml").read_text()
    record = json.loads((tmp_path / "run.json").read_text())
    assert [s["status"] for s in record["stages"]] == ["ran", "ran", "ran"]


def test_second_runner_on_the_same_dir_is_refused(lime, tmp_path):
    with RunDir(tmp_path).lock(), pytest.raises(StageError, match="another `pipeline run`"):
        run_pipeline(lime, tmp_path, stages=make_stages())


def test_commit_swaps_atomically_and_digest_ignores_the_record(tmp_path):
    run = RunDir(tmp_path)
    partial, resuming = run.begin("twin", "a" * 64, resumable=False)
    assert not resuming and partial.name.startswith(".twin.partial-")
    (partial / "x.bin").write_bytes(b"123")
    digest = dir_digest(partial)
    record = run.commit("twin", "a" * 64, partial, {"metrics": {}}, started=0.0)
    assert record["digest"] == digest == dir_digest(tmp_path / "twin")
    assert run.finished("twin", "a" * 64) is not None
    assert run.finished("twin", "b" * 64) is None
    (tmp_path / "twin" / "stage.json").write_text("{half")  # damaged record: not finished
    assert run.record("twin") is None


def test_stage_key_depends_on_config_and_upstream_only():
    k = stage_key("train", 1, {"a": 1, "b": (1.0, 2)}, {"twin": "d1"})
    assert k == stage_key("train", 1, {"b": [1.0, 2], "a": 1}, {"twin": "d1"})
    assert k != stage_key("train", 1, {"a": 2, "b": (1.0, 2)}, {"twin": "d1"})
    assert k != stage_key("train", 1, {"a": 1, "b": (1.0, 2)}, {"twin": "d2"})
    assert k != stage_key("train", 2, {"a": 1, "b": (1.0, 2)}, {"twin": "d1"})
    with pytest.raises(StageError, match="cannot hash a object"):
        canonical(object())


def test_fake_stage_satisfies_the_protocol():
    assert isinstance(FakeStage("twin", (), "twin"), Stage)
    assert not isinstance(Path("x"), Stage)
