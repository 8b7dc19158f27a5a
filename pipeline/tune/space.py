"""The search space: the settings a study searches, their ranges, how a trial draws them."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from schemas.errors import ConfigError, Problem
from schemas.mission import MissionConfig

if TYPE_CHECKING:
    import optuna


@dataclass(frozen=True)
class Param:
    """One searched setting (see :class:`schemas.tune_settings.TuneParam`)."""

    key: str
    low: float | None = None
    high: float | None = None
    log: bool = False
    integer: bool = False
    choices: tuple[Any, ...] | None = None

    def contains(self, value: Any) -> bool:
        if self.choices is not None:
            return value in self.choices
        if not isinstance(value, int | float) or isinstance(value, bool):
            return False
        return self.low <= value <= self.high  # type: ignore[operator]

    def describe(self) -> str:
        if self.choices is not None:
            return "one of " + ", ".join(str(c) for c in self.choices)
        scale = "log " if self.log else ""
        kind = "int " if self.integer else ""
        return f"{kind}{scale}[{self.low:.4g}, {self.high:.4g}]"


def current_value(mission: MissionConfig, key: str) -> Any:
    """The resolved mission's value at a dotted key (SI, as validated)."""
    node: Any = mission.model_dump(mode="json", by_alias=True)
    for part in key.split("."):
        node = node[int(part)] if isinstance(node, list) else node[part]
    return node


def effective_value(mission: MissionConfig, key: str) -> Any:
    """:func:`current_value`, with a default the learner derives made explicit
    (``train.reward_scale`` unset means the steps of one training episode)."""
    if key == "train.reward_scale" and mission.train.reward_scale is None:
        t = mission.train
        return max(1.0, t.episode_duration / mission.episode.decision_interval)
    return current_value(mission, key)


def _around(key: str, value: float, low: float, high: float, log: bool, integer=False) -> Param:
    """A range that also holds the mission's own value (so trial 0 can be the mission as is)."""
    if not (log and value <= 0):
        low, high = min(low, value), max(high, value)
    return Param(key, low, high, log=log, integer=integer)


def default_space(mission: MissionConfig) -> list[Param]:
    """The search when the mission declares no ``tune.space``: around its own settings.

    PPO's learning rate (x1/3 .. x3, log), entropy bonus (1e-4 .. 0.05, log), discount
    (0.95 .. 0.999), clip range (0.1 .. 0.3), epochs (3 .. 15), learning-rate schedule, reward
    scale (1 .. the steps of a training episode, log), the warm start's exploration (0.1, its
    own, 0.3: a few values, so that trials share clones) and frozen critic updates when it has
    one, the share of starts with every wheel high (its own, 0.5) when it has them, and every
    reward weight but the first survival term's (the anchor the others are
    relative to) at x1/3 .. x3 of its own value. Each range is widened to hold the mission's
    value.
    """
    t = mission.train
    steps = max(1.0, t.episode_duration / mission.episode.decision_interval)
    scale = t.reward_scale if t.reward_scale is not None else steps
    space = [
        _around("train.learning_rate", t.learning_rate, t.learning_rate / 3, t.learning_rate * 3,
                True),
        _around("train.ent_coef", t.ent_coef, 1e-4, 0.05, True),
        _around("train.gamma", t.gamma, 0.95, 0.999, False),
        _around("train.clip_range", t.clip_range, 0.1, 0.3, False),
        _around("train.n_epochs", t.n_epochs, 3, 15, False, integer=True),
        Param("train.lr_schedule", choices=("constant", "linear")),
        _around("train.reward_scale", scale, 1.0, steps, True),
    ]
    if t.warm_start is not None:
        w = t.warm_start
        # Three values, not a range: trials with the same exploration share one clone.
        space.append(Param("train.warm_start.explore",
                           choices=tuple(sorted({0.1, round(w.explore, 4), 0.3}))))
        space.append(_around("train.warm_start.critic_updates", w.critic_updates, 0, 30, False,
                             integer=True))
    together = t.starts.wheels_together
    if together:  # the starts with every wheel high at once (and the clones they feed)
        space.append(Param("train.starts.wheels_together",
                           choices=tuple(sorted({round(together, 4), 0.5}))))
    anchor = next((i for i, term in enumerate(mission.reward.terms) if term.kind == "survival"),
                  None)
    for i, term in enumerate(mission.reward.terms):
        if i == anchor or term.weight == 0:
            continue
        lo, hi = sorted((term.weight / 3, term.weight * 3))
        space.append(Param(f"reward.terms.{i}.weight", lo, hi, log=True))
    return space


def search_space(mission: MissionConfig, where: str = "tune.space") -> list[Param]:
    """The mission's ``tune.space``, or :func:`default_space` when it declares none.

    Raises:
        ConfigError: a key that names no mission setting, or choices for a numeric range.
    """
    declared = mission.tune.space
    if not declared:
        return default_space(mission)
    params, problems = [], []
    for key, spec in declared.items():
        try:
            value = current_value(mission, key)
        except (KeyError, IndexError, ValueError, TypeError):
            problems.append(Problem(where, f"tune.space.{key}", "names no setting of this mission "
                                    "(dotted keys as on the command line, list items by index, "
                                    "e.g. reward.terms.1.weight)"))
            continue
        if spec.choices is None and isinstance(value, dict | list):
            problems.append(Problem(where, f"tune.space.{key}", "a range needs a number here; "
                                    "give choices for a section or a list"))
            continue
        params.append(Param(key, spec.low, spec.high, spec.log, spec.int_, spec.choices))
    if problems:
        raise ConfigError(problems)
    return params


def _tidy(value: float) -> float:
    return float(f"{value:.4g}")


def suggest(trial: optuna.Trial, params: Sequence[Param]) -> dict[str, Any]:
    """One value per searched key, drawn by the trial's sampler (rounded to 4 digits)."""
    values: dict[str, Any] = {}
    for p in params:
        if p.choices is not None:
            plain = all(c is None or isinstance(c, bool | int | float | str) for c in p.choices)
            if plain:
                values[p.key] = trial.suggest_categorical(p.key, list(p.choices))
            else:  # lists and mappings: choose by their JSON text
                text = trial.suggest_categorical(p.key, [json.dumps(c) for c in p.choices])
                values[p.key] = json.loads(text)
        elif p.integer:
            values[p.key] = trial.suggest_int(p.key, int(p.low), int(p.high), log=p.log)
        elif p.log and p.high < 0:  # a negative weight: its magnitude on a log scale
            values[p.key] = -_tidy(trial.suggest_float(f"{p.key} (magnitude)", -p.high, -p.low,
                                                       log=True))
        else:
            values[p.key] = _tidy(trial.suggest_float(p.key, p.low, p.high, log=p.log))
    return values


def optuna_params(params: Sequence[Param], values: dict[str, Any]) -> dict[str, Any]:
    """``values`` under the names :func:`suggest` gives Optuna (to queue a trial)."""
    out = {}
    for p in params:
        v = values[p.key]
        if p.choices is not None and not all(
            c is None or isinstance(c, bool | int | float | str) for c in p.choices
        ):
            out[p.key] = json.dumps(v)
        elif p.choices is None and p.log and p.high < 0:
            out[f"{p.key} (magnitude)"] = -v
        else:
            out[p.key] = v
    return out
