"""The ``train:`` defaults that depend on the mission, resolved where the mission is known.

The schema's static defaults (:class:`schemas.train_settings.TrainSettings`) are lime's recipe,
the one that passes the gate: a warm start from the mission's rule-based policy, exploring
starts, rewards x100, a small entropy bonus, a falling learning rate, 10 epochs of 1024-sample
minibatches. The numbers that depend on the mission are derived from it here, by a stated rule,
for every field the mission file (or an override) leaves unset:

- ``gamma``: ``1 - decision_interval / horizon`` with a horizon of :data:`HORIZON_ORBITS` orbits
  (what a decision moves: the battery's recovery after an eclipse, the wheels' build-up), with
  ``1 - gamma`` rounded to one significant figure (lime: 300 s decisions, 5 orbits = 7.9 h:
  0.99);
- ``checkpoint_every_episodes``: the budget (``timesteps``) in training episodes over
  :data:`CHECKPOINTS`, rounded up to whole tens (lime: 347 ten-day episodes: 90);
- ``eval_duration``: the mission's episode (the validate stage's survival horizon);
- ``starts.battery_charge``: :data:`START_CHARGE` (empty to full, as the validate stage samples);
- ``starts.wheel_speed_fraction``: +- (where the "wheels high" sanity case starts + 5 %), at most
  95 %, so the learner flies the states that case samples (lime's 3 orthogonal wheels: 85 %:
  +-90 %; :mod:`schemas.derived_cases`);
- ``starts.max_body_rate``: :data:`START_BODY_RATE` (a drifting CubeSat tumbles at a few deg/s);
- ``starts.wheels_together``: :data:`WHEELS_TOGETHER` of the starts put every wheel at one
  saturation (each its own sign) drawn in ``starts.wheels_together_saturation``: from where the
  "wheels high" case starts to :data:`WHEEL_START_PAST_CASE` past it, at most
  :data:`WHEEL_START_CAP` (lime: 85-90 %). Drawn independently, every wheel is high at once in
  almost no start, and the rule-based teacher, which dumps early in sunlight, rarely reaches that
  corner either, least of all in eclipse, where the case asks for a dump all the same;
- ``warm_start`` (unless the file writes ``warm_start: null``): teacher ``rule_based`` with
  ``battery_critical`` at the top of the ``battery_low_sunlit_charge`` case's battery range
  (the teacher then charges a sunlit battery there before it dumps non-critical wheels: lime
  15 %), and ``states`` = ``timesteps``.

Set fields are kept as written. :func:`resolve_train` returns the resolved section and, per
derived field, the rule in words (``pipeline check`` prints them).
"""

from __future__ import annotations

import math
from typing import Any

from schemas.spacecraft import Range
from schemas.train_settings import TrainingStarts, TrainSettings, WarmStart

#: Orbits a decision's consequences are discounted over (gamma's horizon).
HORIZON_ORBITS = 5
#: Checkpoints over the training budget (checkpoint 0, the clone, comes on top).
CHECKPOINTS = 4
#: Exploring starts: the battery from nearly empty to full.
START_CHARGE = (0.05, 1.0)
#: Exploring starts: each body-rate component within +- this.
START_BODY_RATE = "6 deg/s"
#: The wheel start range reaches this far past where the "wheels high" case starts, and no
#: further than :data:`WHEEL_START_CAP`.
WHEEL_START_PAST_CASE = 0.05
WHEEL_START_CAP = 0.95
#: Exploring starts: the share of starts with every wheel at one saturation past the
#: "wheels high" case's start (:mod:`twin.starts`).
WHEELS_TOGETHER = 0.25
#: The sanity case whose battery range the teacher's ``battery_critical`` follows.
CHARGE_CASE = "battery_low_sunlit_charge"


def _one_figure(x: float) -> float:
    """``x`` rounded to one significant figure."""
    if x <= 0:
        return x
    exponent = math.floor(math.log10(x))
    return round(round(x / 10 ** exponent) * 10 ** exponent, 12)


def _hours(seconds: float) -> str:
    return f"{seconds / 3600:.1f} h" if seconds >= 3600 else f"{seconds / 60:.0f} min"


def derived_gamma(decision_interval_s: float, period_s: float) -> tuple[float, str]:
    """gamma for a :data:`HORIZON_ORBITS`-orbit horizon, and the rule in words."""
    horizon = HORIZON_ORBITS * period_s
    one_minus = _one_figure(min(0.5, decision_interval_s / horizon))
    gamma = round(1.0 - one_minus, 12)
    return gamma, (f"1 - {decision_interval_s:g} s decisions / {_hours(horizon)} horizon "
                   f"({HORIZON_ORBITS} orbits of {period_s / 60:.0f} min), 1 - gamma to one figure")


def derived_checkpoint_every(timesteps: int, steps_per_episode: int) -> tuple[int, str]:
    """Training episodes per checkpoint: the budget over :data:`CHECKPOINTS`, up to tens."""
    budget = timesteps / steps_per_episode
    per = budget / CHECKPOINTS
    every = max(1, math.ceil(per / 10 - 1e-9) * 10 if per >= 10 else math.ceil(per - 1e-9))
    return every, (f"{budget:.0f} training episodes of {steps_per_episode} steps in the budget "
                   f"/ {CHECKPOINTS} checkpoints, rounded up to tens")


def _charge_case_top(mission: Any) -> float | None:
    case = next((c for c in mission.validate_settings.sanity_cases if c.name == CHARGE_CASE), None)
    if case is None or "battery_charge" not in case.region:
        return None
    return float(case.region["battery_charge"].high)


def resolve_train(mission: Any) -> tuple[TrainSettings, dict[str, str]]:
    """``mission.train`` with its mission-dependent defaults derived (module docstring), and
    ``{field path: rule in words}`` for the derived ones."""
    from schemas.derived_cases import wheel_bounds

    t = mission.train
    given = t.model_fields_set
    notes: dict[str, str] = {}
    update: dict[str, Any] = {}
    dt = float(mission.episode.decision_interval)
    if "gamma" not in given:
        update["gamma"], notes["gamma"] = derived_gamma(dt, mission.orbit.period_s)
    episode_s = float(t.episode_duration)
    steps = max(1, round(episode_s / dt))
    if "checkpoint_every_episodes" not in given:
        every, why = derived_checkpoint_every(t.timesteps, steps)
        update["checkpoint_every_episodes"], notes["checkpoint_every_episodes"] = every, why
    if "eval_duration" not in given or t.eval_duration is None:
        update["eval_duration"] = float(mission.episode.duration)
        notes["eval_duration"] = "the mission's episode (episode.duration)"

    starts_given = t.starts.model_fields_set if "starts" in given else set()
    starts: dict[str, Any] = {}
    if "battery_charge" not in starts_given:
        starts["battery_charge"] = Range(low=START_CHARGE[0], high=START_CHARGE[1])
        notes["starts.battery_charge"] = (f"{100 * START_CHARGE[0]:g}-{100 * START_CHARGE[1]:g} %: "
                                          "near empty to full, as the validate stage samples")
    if "wheel_speed_fraction" not in starts_given:
        _, high = wheel_bounds(mission)
        reach = round(min(WHEEL_START_CAP, high + WHEEL_START_PAST_CASE), 4)
        starts["wheel_speed_fraction"] = Range(low=-reach, high=reach)
        notes["starts.wheel_speed_fraction"] = (
            f"+-{100 * reach:g} %: {100 * WHEEL_START_PAST_CASE:g} % past where the wheels-high "
            f"case starts ({100 * high:g} %, from the wheel geometry), at most "
            f"{100 * WHEEL_START_CAP:g} %")
    if "wheels_together" not in starts_given:
        starts["wheels_together"] = WHEELS_TOGETHER
        notes["starts.wheels_together"] = (
            f"{WHEELS_TOGETHER:g} of the starts with every wheel at one saturation, as the "
            "validate stage's wheel_saturation sets them; drawn on its own, each wheel is "
            "rarely high with the others")
    if "wheels_together_saturation" not in starts_given:
        _, high = wheel_bounds(mission)
        top = round(max(high, min(WHEEL_START_CAP, high + WHEEL_START_PAST_CASE)), 4)
        starts["wheels_together_saturation"] = Range(low=high, high=top)
        notes["starts.wheels_together_saturation"] = (
            f"{100 * high:g}-{100 * top:g} %: from where the wheels-high case starts to "
            f"{100 * WHEEL_START_PAST_CASE:g} % past it, at most {100 * WHEEL_START_CAP:g} %")
    if "max_body_rate" not in starts_given:
        starts["max_body_rate"] = START_BODY_RATE
        notes["starts.max_body_rate"] = "a drifting CubeSat tumbles at a few deg/s"
    if starts:
        derived = TrainingStarts(**starts)  # the set fields are kept as validated
        update["starts"] = t.starts.model_copy(update={k: getattr(derived, k) for k in starts})

    if "warm_start" not in given or t.warm_start is not None:
        ws = t.warm_start if "warm_start" in given else None
        ws_given = ws.model_fields_set if ws is not None else set()
        fields: dict[str, Any] = {k: getattr(ws, k) for k in ws_given}
        if ws is None:
            notes["warm_start"] = "the mission's rule-based policy, cloned before PPO"
        if "states" not in ws_given:
            fields["states"] = t.timesteps
            notes["warm_start.states"] = "train.timesteps"
        if "thresholds" not in ws_given:
            top = _charge_case_top(mission)
            fields["thresholds"] = {} if top is None else {"battery_critical": top}
            if top is not None:
                notes["warm_start.thresholds"] = (
                    f"the top of the {CHARGE_CASE} case's battery range: the teacher "
                    "charges a sunlit battery there before it dumps non-critical wheels")
        update["warm_start"] = WarmStart(**fields)
    resolved = t.model_copy(update=update)
    return resolved, notes


def derived_lines(mission: Any) -> list[str]:
    """``pipeline check``'s lines: each derived train setting, its value and its rule."""
    notes = mission.train_derived
    if not notes:
        return []
    t = mission.train
    lines = ["train defaults derived from the mission:"]
    for path, why in notes.items():
        node: Any = t
        for part in path.split("."):
            node = getattr(node, part)
        lines.append(f"  train.{path} {_show(path, node)} (derived: {why})")
    return lines


def _show(path: str, value: Any) -> str:
    if isinstance(value, Range):
        return f"{value.low:g} .. {value.high:g}"
    if isinstance(value, WarmStart):
        return value.teacher
    if isinstance(value, int):
        return str(value)
    if isinstance(value, dict):
        return ", ".join(f"{k} {v:g}" for k, v in value.items()) or "none"
    if path == "eval_duration":
        return f"{value / 86400:g} day"
    if path == "starts.max_body_rate":
        return f"{math.degrees(value):g} deg/s"
    return f"{value:g}"
