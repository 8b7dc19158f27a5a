"""The reward: the mission's weighted terms, per step, batched.

Each term's raw value per step (``f = interval / episode duration``, so a full episode of a
per-step term sums to at most 1):

| kind | raw value per step |
|---|---|
| survival | ``f`` while alive after the step (the research's reward: the fraction survived) |
| failure | 1 on the step a failure check fires |
| mode_time | ``f`` when the step's action is ``term.action`` |
| battery_low | ``f * max(0, threshold - charge fraction) / threshold`` |
| wheel_high | ``f * max(0, max wheel fraction - threshold) / (1 - threshold)`` |
| momentum_high | ``f * max(0, level - threshold) / (1 - threshold)`` (level: below) |
| intervention | ``f`` when the step's action is not a drift |
| magnetorquer_energy | rod (or thruster) energy of the step [J] |
| action_change | 1 when the action differs from the previous step's |

The momentum level is ``|J omega + sum h_wheel| / min(Js * max speed)``: the total angular
momentum, body and wheels, that the wheels must hold once control resumes, per the smallest
wheel's capacity (:meth:`twin.plant.Plant.momentum_level`, the rule-based policy's measure).

The reward is ``sum weight * raw``. An intervention or mode_time term with ``battery_above``
and/or ``wheels_below`` counts only on steps that *begin* (the state the agent decided on) with
the battery charge fraction above and every wheel's speed fraction below those levels.
"""

from __future__ import annotations

import numpy as np

from schemas.episode import RewardTerm
from schemas.mission import MissionConfig
from twin.engines.base import StepOutcome
from twin.plant import Plant
from twin.state import BatchState


def term_label(kind: str, action: str | None) -> str:
    """Key of a term in ``info`` (``reward/mode_time:drift``)."""
    return f"reward/{kind}" + (f":{action}" if action else "")


class RewardModel:
    """The weighted terms of ``mission.reward`` (see the module docstring)."""

    def __init__(self, mission: MissionConfig, plant: Plant, duration_s: float):
        self.f = float(mission.episode.decision_interval) / float(duration_s)
        self.terms = mission.reward.terms
        names = [a.name for a in mission.actions]
        self.labels = [term_label(t.kind, t.action) for t in self.terms]
        self._action_index = [names.index(t.action) if t.action else -1 for t in self.terms]
        self._plant = plant
        # What the step loop reads per term, looked up once.
        self._rows = [
            (t.kind, label, a_idx, t.weight, t.threshold, t)
            for t, label, a_idx in zip(self.terms, self.labels, self._action_index, strict=True)
        ]
        #: Whether a term needs the state at the start of the step (see :meth:`health`).
        self.needs_start = any(t.conditioned for t in self.terms)

    def health(self, batch: BatchState) -> tuple[np.ndarray, np.ndarray]:
        """Battery charge fraction and largest wheel speed fraction of ``batch`` now."""
        p = self._plant
        soc = batch.charge_J / p.capacity_J
        return soc, np.max(np.abs(batch.wheel_speeds) / p.wheel_max_speed, axis=-1)

    def __call__(
        self,
        batch: BatchState,
        action: np.ndarray,
        prev_action: np.ndarray,
        out: StepOutcome,
        start: tuple[np.ndarray, np.ndarray] | None = None,
        end: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Total reward (n,) and each term's weighted value by label.

        ``start`` is :meth:`health` of the state before the step (needed when
        :attr:`needs_start`), ``end`` of ``batch`` after it (computed here when not given).
        """
        p, f = self._plant, self.f
        soc, wheel = end if end is not None else self.health(batch)
        failed = out.failure != 0
        total = np.zeros(len(action))
        parts: dict[str, np.ndarray] = {}
        for k, label, a_idx, weight, threshold, term in self._rows:
            if k == "survival":
                raw = np.where(failed, 0.0, f)
            elif k == "failure":
                raw = failed.astype(float)
            elif k == "mode_time":
                raw = np.where(action == a_idx, f, 0.0)
            elif k == "battery_low":
                raw = f * np.maximum(0.0, threshold - soc) / max(threshold, 1e-9)
            elif k == "wheel_high":
                raw = f * np.maximum(0.0, wheel - threshold) / max(1.0 - threshold, 1e-9)
            elif k == "momentum_high":
                level = p.momentum_level(batch.omega_B, batch.wheel_speeds)
                raw = f * np.maximum(0.0, level - threshold) / max(1.0 - threshold, 1e-9)
            elif k == "intervention":
                raw = np.where(p.action_kind[action] != 0, f, 0.0)
            elif k == "magnetorquer_energy":
                raw = out.magnetorquer_energy_J
            elif k == "action_change":
                raw = ((prev_action >= 0) & (action != prev_action)).astype(float)
            else:  # pragma: no cover - RewardKind is a closed Literal
                raise ValueError(f"unknown reward kind {k!r}")
            if term.conditioned:
                raw = np.where(self._healthy(term, start, len(action)), raw, 0.0)
            value = weight * raw
            parts[label] = parts.get(label, 0.0) + value
            total += value
        return total, parts

    @staticmethod
    def _healthy(
        term: RewardTerm, start: tuple[np.ndarray, np.ndarray] | None, n: int
    ) -> np.ndarray:
        """Where the step began healthy by ``term``'s ``battery_above`` / ``wheels_below``."""
        if start is None:
            raise ValueError(f"{term.kind} with a health condition needs the start-of-step state")
        soc0, wheel0 = start
        healthy = np.ones(n, dtype=bool)
        if term.battery_above is not None:
            healthy &= soc0 > term.battery_above
        if term.wheels_below is not None:
            healthy &= wheel0 < term.wheels_below
        return healthy
