"""The pipeline's stages, in run order: twin -> train -> validate -> bundle.

Each stage is a class in its own module (see :mod:`pipeline.stages.base` for the contract);
:data:`STAGES` is the order the runner (:mod:`pipeline.runner`) walks them in.
"""

from __future__ import annotations

from pipeline.stages.base import Stage
from pipeline.stages.bundle import BundleStage
from pipeline.stages.train import TrainStage
from pipeline.stages.twin import TwinStage
from pipeline.stages.validate import ValidateStage

#: The stage classes in run order.
STAGES: tuple[type[Stage], ...] = (TwinStage, TrainStage, ValidateStage, BundleStage)


def default_stages() -> list[Stage]:
    """One instance of each stage in :data:`STAGES`, in order (what ``pipeline run`` runs)."""
    return [stage() for stage in STAGES]


__all__ = ["STAGES", "BundleStage", "Stage", "TrainStage", "TwinStage", "ValidateStage",
           "default_stages"]
