"""The ordered stage registry: twin -> train -> validate -> bundle.

A stage module registers itself with one line in :data:`STAGE_MODULES` (module path, class name).
A module that is not there yet (or fails to import because an optional part is missing) is left
out, and the runner runs the stages that exist; :func:`stages` says why one is missing.
"""

from __future__ import annotations

import importlib

from pipeline.stages.base import NullProgress, Stage, StageContext

#: (module, class) in run order. Add a stage with one line here.
STAGE_MODULES: tuple[tuple[str, str], ...] = (
    ("pipeline.stages.twin", "TwinStage"),
    ("pipeline.stages.train", "TrainStage"),
    ("pipeline.stages.validate", "ValidateStage"),
    ("pipeline.stages.bundle", "BundleStage"),
)


def stages() -> tuple[list[Stage], dict[str, str]]:
    """The registered stages that import, in order, and why each missing one is missing.

    Returns:
        ``(stages, missing)`` where ``missing`` maps a stage module to the import error text.
    """
    found: list[Stage] = []
    missing: dict[str, str] = {}
    for module_name, class_name in STAGE_MODULES:
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as exc:
            if exc.name != module_name:
                raise  # the module exists but one of its own imports is missing: a real bug
            missing[module_name] = "not built yet"
            continue
        found.append(getattr(module, class_name)())
    return found, missing


__all__ = ["STAGE_MODULES", "NullProgress", "Stage", "StageContext", "stages"]
