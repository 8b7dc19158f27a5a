"""The ``tune:`` section: what ``pipeline tune`` searches and how (Optuna TPE, median pruning)."""

from __future__ import annotations

from typing import Any

from pydantic import Field, model_validator

from schemas.quantity import Q
from schemas.specs import Frozen


class TuneParam(Frozen):
    """One searched setting: a range (``low``/``high``) or a list of ``choices``.

    Attributes:
        low: Lowest value (with ``high``).
        high: Highest value.
        log: Sample on a log scale (both bounds non-zero and of one sign; negative ranges such
            as a failure weight are sampled by magnitude).
        int: Sample whole numbers.
        choices: The values to choose from (numbers, strings with units, flags), instead of a
            range.
    """

    low: float | None = None
    high: float | None = None
    log: bool = False
    int_: bool = Field(default=False, alias="int")
    choices: tuple[Any, ...] | None = Field(default=None, min_length=1)

    model_config = {**Frozen.model_config, "populate_by_name": True}

    @model_validator(mode="after")
    def _shape(self) -> TuneParam:
        ranged = self.low is not None or self.high is not None
        if self.choices is not None:
            if ranged or self.log or self.int_:
                raise ValueError("give either choices or a range (low, high, log, int), not both")
            return self
        if self.low is None or self.high is None:
            raise ValueError("a searched setting needs low and high, or choices")
        if not self.low < self.high:
            raise ValueError(f"low must be below high, got low {self.low:g}, high {self.high:g}")
        if self.log and self.low * self.high <= 0:
            raise ValueError(
                f"a log range needs both bounds non-zero and of one sign, got [{self.low:g}, "
                f"{self.high:g}]"
            )
        return self


class ScreenSettings(Frozen):
    """The screening profile of the validate stage that ranks trials (``tune.screen``).

    The same grids, sanity cases, monotone checks and thresholds as the mission's ``validate:``
    section; only the survival comparison is flown on fewer and shorter episodes (on every
    engine, never more or longer than the full gate's). Validate's cost is nearly all survival
    episodes, so the defaults (6 episodes of 30 days against 20 of the mission's length)
    cost about 5 % of a full validate on a six-month mission.

    Attributes:
        survival_episodes: Survival episodes of the screen (at most the full gate's).
        survival_duration: [s] Length of each screening episode (at most the full gate's).
    """

    survival_episodes: int = Field(default=6, gt=0)
    survival_duration: Q("time", positive=True) = 30 * 86400.0  # type: ignore[valid-type]


class TuneSettings(Frozen):
    """How ``pipeline tune`` searches (see docs/training.md, "Tuning").

    Attributes:
        space: Dotted mission keys (as on the command line: ``train.learning_rate``,
            ``reward.terms.1.weight``) and their ranges. Empty: the default space derived from
            the mission's own ``train:`` settings and reward weights.
        trials: Trials of a study (``--trials`` overrides it).
        seed: Seed of the TPE sampler.
        startup_trials: Trials sampled at random before TPE models the results (the first is
            the mission's own settings when they lie in the space).
        prune_after_trials: Finished trials before the median pruner stops any.
        warmup_checkpoints: Checkpoints of a trial before it may be pruned (the warm start's
            checkpoint 0 counts).
        screen: The validate profile every trial is ranked on (``null``: every trial runs the
            full validate stage).
        confirm: Trials validated in full after the screen: the best this many by the screen
            among those whose screen passed. Only a full gate decides whether a trial passes.
    """

    space: dict[str, TuneParam] = Field(default_factory=dict)
    trials: int = Field(default=20, gt=0)
    seed: int = 0
    startup_trials: int = Field(default=5, ge=0)
    prune_after_trials: int = Field(default=3, ge=0)
    warmup_checkpoints: int = Field(default=2, ge=0)
    screen: ScreenSettings | None = ScreenSettings()
    confirm: int = Field(default=1, ge=1)
