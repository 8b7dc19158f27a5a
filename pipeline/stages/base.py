"""What a pipeline stage is: a typed function from a mission and upstream outputs to a directory.

A stage never decides where it writes or whether it runs: the runner (:mod:`pipeline.runner`)
hashes the stage's :meth:`Stage.config_key` with its upstream outputs, skips the stage when a
finished output with that key exists, and otherwise hands it a fresh (or, for a resumable stage,
a half-finished) directory that it renames into place only when :meth:`Stage.run` returns.

Contract:

* ``name``: ``"twin"``, ``"train"``, ``"validate"``, ``"bundle"``, ...
* ``needs``: names of the upstream stages whose finished output dirs arrive in ``ctx.inputs``.
* ``config_key(mission)``: the part of the mission the stage depends on (pydantic models, plain
  containers and numbers). Changing it reruns the stage and everything downstream of it.
* ``run(ctx)``: write artifacts under ``ctx.out_dir`` and return a JSON-able summary. The summary
  may hold ``artifacts`` (name -> path relative to ``out_dir``) and ``metrics`` (name -> number);
  the runner prints both in its closing table.
* ``resumable`` (optional, default ``False``): when ``True`` the runner keeps a half-written
  output dir of a killed run (same key only) and passes it back, so the stage can continue from
  its own checkpoints. A non-resumable stage always starts from an empty dir.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

from pipeline.progress import Progress

if TYPE_CHECKING:
    from schemas.mission import MissionConfig


@dataclass(frozen=True)
class StageContext:
    """Everything a stage's ``run`` receives.

    Attributes:
        mission: The resolved mission.
        out_dir: This stage's output dir (write here; the runner makes it atomic).
        inputs: Finished output dirs of upstream stages, by stage name.
        force: ``pipeline run --force`` (the bundle gate uses it).
        progress: Where to report progress (see :class:`pipeline.progress.Progress`).
    """

    mission: MissionConfig
    out_dir: Path
    inputs: dict[str, Path]
    force: bool
    progress: Progress


@runtime_checkable
class Stage(Protocol):
    """A pipeline stage (see the module docstring for the contract)."""

    name: str
    needs: tuple[str, ...]

    def config_key(self, mission: MissionConfig) -> Any: ...

    def run(self, ctx: StageContext) -> dict[str, Any]: ...
