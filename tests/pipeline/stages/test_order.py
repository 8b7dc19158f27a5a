"""pipeline.stages.STAGES: the four stages in run order, each after the stages it needs."""

from __future__ import annotations

from pipeline.stages import STAGES, default_stages
from pipeline.stages.base import Stage


def test_the_stages_run_twin_train_validate_bundle():
    assert [s.name for s in STAGES] == ["twin", "train", "validate", "bundle"]


def test_every_stage_comes_after_the_stages_it_needs():
    seen: set[str] = set()
    for stage in default_stages():
        assert isinstance(stage, Stage)
        assert set(stage.needs) <= seen, (stage.name, stage.needs, seen)
        seen.add(stage.name)
