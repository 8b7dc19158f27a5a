"""Executors: where a sweep's trials run. ``local`` (this process, the default) or ``ray``.

Both run the same function, :func:`pipeline.sweep.executors.worker.run_trial`, on each trial: a normal
:func:`pipeline.runner.run_pipeline` into the trial's run dir on the shared storage, so a trial's
checkpoints, resume and caching are the training stage's own. Ray is imported only when the ray
executor is made; the local executor needs no Ray installed.
"""

from __future__ import annotations

from typing import Any

from pipeline.sweep.executors.base import Executor
from pipeline.sweep.executors.local import LocalExecutor
from pipeline.sweep.executors.worker import run_trial, trial_stages
from schemas.errors import ConfigError, Problem

EXECUTORS = ("local", "ray")


def make_executor(kind: str, **options: Any) -> Executor:
    """Build an executor by name.

    Args:
        kind: ``local`` or ``ray``.
        **options: For ``ray``: see :class:`pipeline.sweep.executors.ray_cluster.RayExecutor`.
            ``local`` accepts none besides ``address=None``.

    Raises:
        ConfigError: an unknown executor, a Ray option given to the local executor, or
            ``ray`` without Ray installed.
    """
    if kind == "local":
        given = sorted(k for k, v in options.items() if v is not None)
        if given:
            raise ConfigError(
                [Problem("--executor", "local", f"options {', '.join(given)} need --executor ray")]
            )
        return LocalExecutor()
    if kind == "ray":
        from pipeline.sweep.executors.ray_cluster import RayExecutor

        return RayExecutor(**{k: v for k, v in options.items() if v is not None})
    raise ConfigError(
        [Problem("--executor", "", f"expected one of {', '.join(EXECUTORS)}, got {kind!r}")]
    )


__all__ = ["EXECUTORS", "Executor", "LocalExecutor", "make_executor", "run_trial", "trial_stages"]
