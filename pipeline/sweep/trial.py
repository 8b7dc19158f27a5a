"""The records a sweep passes around: a :class:`Trial` to run and the :class:`TrialOutcome` of it.

A leaf: the expansion (:mod:`pipeline.sweep.expand`) makes trials, the executors
(:mod:`pipeline.sweep.executors`) turn them into outcomes, the table
(:mod:`pipeline.sweep.table`) reads both, and the driver (:mod:`pipeline.sweep.driver`) ties
them together.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from schemas.mission import MissionConfig

#: The sweep dir's subdir holding one run dir per trial.
TRIALS_DIR = "trials"
#: The last stage a trial runs; the best trial runs the rest.
TRIAL_LAST_STAGE = "train"


@dataclass(frozen=True)
class Trial:
    """One point of a sweep: a resolved mission and what makes it differ from its siblings.

    Attributes:
        trial_id: Stable name of its run dir (``003-lime-1a2b3c4d``).
        source: The mission file it came from.
        settings: The swept keys and this trial's value for each (as written, with units).
        mission: The resolved, validated mission (one seed in ``train.seeds``).
        composed: The composed mission (with units), saved as the trial's ``mission.yaml``.
    """

    trial_id: str
    source: str
    settings: dict[str, Any]
    mission: MissionConfig
    composed: dict[str, Any]


@dataclass
class TrialOutcome:
    """What running one trial gave.

    Attributes:
        trial_id: The trial's id.
        status: ``done`` or ``failed``.
        run_dir: The trial's run dir.
        stages: Per stage: name, status (``ran``/``resumed``/``cached``/...), duration, summary.
        wall_s: [s] Wall time of the last attempt, as the executor saw it.
        attempts: Attempts the executor made (retries after a killed worker count).
        error: Why it failed (empty when done).
        node: Where the last attempt ran (host name and pid).
    """

    trial_id: str
    status: str
    run_dir: str
    stages: list[dict[str, Any]] = field(default_factory=list)
    wall_s: float = 0.0
    attempts: int = 1
    error: str = ""
    node: str = ""

    def stage(self, name: str) -> dict[str, Any] | None:
        """The record of one stage, or None when the trial did not get there."""
        return next((s for s in self.stages if s.get("name") == name), None)
