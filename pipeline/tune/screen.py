"""The screen: the validate stage on fewer and shorter survival episodes, same gate otherwise.

A trial is ranked on its screen (``tune.screen``); the best ``tune.confirm`` trials whose screen
passed then run the full validate stage in their run dirs (:mod:`pipeline.tune.study`). The
screen is a stage of its own (``screen/`` in the trial's run dir), keyed by the screened
validate settings, so it is cached and resumed like any stage.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

from schemas.mission import MissionConfig
from schemas.tune_settings import ScreenSettings
from schemas.validate_settings import EngineSurvival

#: The screen's stage name (its dir in a trial's run dir).
SCREEN_STAGE = "screen"


def screened(mission: MissionConfig, screen: ScreenSettings) -> MissionConfig:
    """The mission with its survival comparison cut to the screen's episodes and length on
    every engine (never more or longer than the full gate's); grids, cases, checks, thresholds
    and sampling are the mission's."""
    v = mission.validate_
    episodes = min(v.survival_episodes, screen.survival_episodes)
    full = v.survival_duration if v.survival_duration is not None else mission.episode.duration
    duration = min(full, screen.survival_duration)
    per_engine: dict[str, EngineSurvival] = {}
    for engine in (*v.engines, "randomised"):
        own = v.engine_survival.get(engine)
        own_episodes = own.episodes if own is not None and own.episodes is not None else None
        own_duration = own.duration if own is not None and own.duration is not None else None
        per_engine[engine] = EngineSurvival.model_construct(  # values in SI, validated already
            episodes=min(own_episodes or v.survival_episodes, episodes),
            duration=min(own_duration or full, duration),
        )
    cut = v.model_copy(update={"survival_episodes": episodes, "survival_duration": duration,
                               "engine_survival": per_engine})
    return mission.model_copy(update={"validate_": cut})


class ScreenStage:
    """The validate stage run on :func:`screened` missions, under its own name and key.

    Args:
        validate: The pipeline's validate stage.
        screen: The screening profile.
    """

    name = SCREEN_STAGE

    def __init__(self, validate: Any, screen: ScreenSettings):
        self.validate, self.screen = validate, screen
        self.needs = tuple(validate.needs)
        self.version = getattr(validate, "version", 1)

    def config_key(self, mission: MissionConfig) -> Any:
        return {"screen": self.screen, "validate": self.validate.config_key(
            screened(mission, self.screen))}

    def run(self, ctx: Any) -> dict[str, Any]:
        ctx.progress.log(f"screen: survival on {self.screen.survival_episodes} episodes of "
                         f"{self.screen.survival_duration / 86400:g} days (the gate's cases and "
                         "thresholds otherwise)")
        return self.validate.run(dataclasses.replace(ctx, mission=screened(ctx.mission,
                                                                           self.screen)))


def with_screen(stages: Sequence[Any], screen: ScreenSettings, validate: str = "validate"
                ) -> list[Any]:
    """``stages`` with the screen inserted before the validate stage."""
    out = []
    for stage in stages:
        if stage.name == validate:
            out.append(ScreenStage(stage, screen))
        out.append(stage)
    return out
