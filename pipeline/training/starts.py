"""The mission the learner's episodes fly: ``train.starts`` replaces the initial conditions."""

from __future__ import annotations

from typing import Any

from schemas.mission import MissionConfig


def training_mission(mission: MissionConfig) -> MissionConfig:
    """The mission the learner's episodes fly: ``train.starts`` replaces the initial conditions.

    Held-out evaluation keeps ``mission`` itself, so checkpoints are scored on nominal starts.
    """
    starts = mission.train.starts
    update: dict[str, Any] = {}
    if starts.battery_charge is not None:
        update["battery"] = mission.battery.model_copy(
            update={"initial_charge": starts.battery_charge}
        )
    initial: dict[str, Any] = {}
    if starts.wheel_speed_fraction is not None:
        initial["wheel_speed_fraction"] = starts.wheel_speed_fraction
    if starts.max_body_rate is not None:
        initial["max_body_rate"] = starts.max_body_rate
    if starts.wheels_together is not None:  # its saturation matters only with it
        initial["wheels_together"] = starts.wheels_together
        if starts.wheels_together_saturation is not None:
            initial["wheels_together_saturation"] = starts.wheels_together_saturation
    if initial:
        update["episode"] = mission.episode.model_copy(
            update={"initial": mission.episode.initial.model_copy(update=initial)}
        )
    return mission.model_copy(update=update) if update else mission
