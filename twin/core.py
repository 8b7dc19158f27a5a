"""The batched step shared by the single env, the vector env and the baselines.

:class:`TwinCore` owns an engine of ``n`` copies, one random generator per copy, the observer
and the reward. It knows nothing about Gymnasium or stable-baselines3; the env classes wrap it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from schemas.errors import ConfigError, Problem
from schemas.mission import MissionConfig
from twin.engines import make_engine
from twin.engines.base import StepOutcome
from twin.observation import Observer
from twin.plant import Plant
from twin.reward import RewardModel
from twin.sensors import SensorModel
from twin.state import FAILURES, SatState, sat_state


@dataclass
class StepBatch:
    """One batched step: arrays over copies, plus the weighted reward terms by label."""

    obs: np.ndarray
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    outcome: StepOutcome
    terms: dict[str, np.ndarray]
    sim_time_s: np.ndarray
    eclipse: np.ndarray
    battery_charge_fraction: np.ndarray
    max_wheel_speed_fraction: np.ndarray


class TwinCore:
    """``n`` copies of the twin of one mission, stepped together."""

    def __init__(self, mission: MissionConfig, n: int, duration_s: float | None = None):
        self.mission = mission
        self.n = n
        self.duration_s = float(duration_s if duration_s is not None else mission.episode.duration)
        interval = float(mission.episode.decision_interval)
        if self.duration_s < interval:
            raise ConfigError(
                [Problem(f"mission {mission.name!r}", "duration_s",
                         f"expected at least one decision interval ({interval:g} s), "
                         f"got {self.duration_s:g} s")]
            )
        self.max_steps = int(np.ceil(self.duration_s / interval - 1e-9))
        self.engine = make_engine(mission, n, self.duration_s)
        self.plant = Plant.from_mission(mission)
        self.observer = Observer(mission.observation_spec, self.plant)
        self.reward_model = RewardModel(mission, self.plant, self.duration_s)
        self.rngs = [np.random.default_rng() for _ in range(n)]
        u = mission.uncertainty
        #: The telemetry columns' errors (uncertainty.sensors; None without sensor errors or
        #: an uncertain battery resistance), and each copy's errors at its last observation.
        self.sensors = (SensorModel(mission, self.plant, n)
                        if u.sensors or u.battery_resistance is not None else None)
        self.sensor_errors = (np.zeros((n, len(self.sensors.columns)))
                              if self.sensors is not None else None)
        self.steps = np.zeros(n, dtype=np.int64)
        self.failure_names = FAILURES
        self._n_actions = len(mission.actions)
        self._action_names = [a.name for a in mission.actions]

    def seed(self, i: int, seed: int | None) -> None:
        """Reseed copy ``i``'s generator (``seed`` as for ``np.random.default_rng``)."""
        self.rngs[i] = np.random.default_rng(seed)

    def reset(self, index: np.ndarray) -> np.ndarray:
        """Reset the copies in ``index``; return the observations of all copies."""
        index = np.asarray(index, dtype=int)
        self.engine.reset(index, [self.rngs[i] for i in index])
        self.steps[index] = 0
        if self.sensors is not None:
            self.sensors.draw(index, [self.rngs[i] for i in index])
        return self._observe(index)

    def _observe(self, rows: np.ndarray) -> np.ndarray:
        """The observations of all copies; sensor errors drawn for ``rows`` only (the others'
        rows are not read, and their generators stay untouched)."""
        batch = self.engine.state
        if self.sensors is None:
            return self.observer(batch)
        raw = self.observer.raw(batch)
        errors = self.sensors.errors(rows, self.rngs)
        self.sensor_errors[rows] = errors
        pert = getattr(self.engine, "perturbation", None)
        self.sensors.apply(raw, batch, rows, errors,
                           None if pert is None else pert.resistance_scale,
                           None if pert is None else pert.capacity_J)
        return self.observer.finish(raw)

    def step(self, action: np.ndarray) -> StepBatch:
        """Advance every copy one decision interval (no auto-reset here)."""
        action = np.asarray(action, dtype=np.int64).reshape(self.n)
        if ((action < 0) | (action >= self._n_actions)).any():
            raise ValueError(f"action must be in [0, {self._n_actions}), got {action.tolist()}")
        batch = self.engine.state
        prev = batch.action.copy()
        start = self.reward_model.health(batch) if self.reward_model.needs_start else None
        out = self.engine.advance(action)
        self.steps += 1
        end = self.reward_model.health(batch)
        reward, terms = self.reward_model(batch, action, prev, out, start, end)
        terminated = out.failure != 0
        truncated = (self.steps >= self.max_steps) & ~terminated
        return StepBatch(
            obs=self._observe(np.arange(self.n)),
            reward=reward,
            terminated=terminated,
            truncated=truncated,
            outcome=out,
            terms=terms,
            sim_time_s=batch.t_s.copy(),
            eclipse=batch.sunlit < 0.5,
            battery_charge_fraction=end[0],
            max_wheel_speed_fraction=end[1],
        )

    def info(self, b: StepBatch, i: int) -> dict[str, object]:
        """The ``info`` dict of copy ``i`` for one step."""
        code = int(b.outcome.failure[i])
        info = {
            "sim_time_s": float(b.sim_time_s[i]),
            "failure": FAILURES[code],
            "failure_time_s": float(b.outcome.failure_time_s[i]) if code else None,
            "eclipse": bool(b.eclipse[i]),
            "battery_charge_fraction": float(b.battery_charge_fraction[i]),
            "max_wheel_speed_fraction": float(b.max_wheel_speed_fraction[i]),
            "magnetorquer_energy_J": float(b.outcome.magnetorquer_energy_J[i]),
            "action": self._action_names[int(self.engine.state.action[i])],
        }
        for label, value in b.terms.items():
            info[label] = float(value[i])
        return info

    def infos(self, b: StepBatch) -> list[dict[str, object]]:
        """The ``info`` dicts of every copy (same content as :meth:`info`, built in bulk)."""
        names = self._action_names
        codes = b.outcome.failure.tolist()
        cols = {
            "sim_time_s": b.sim_time_s.tolist(),
            "eclipse": b.eclipse.tolist(),
            "battery_charge_fraction": b.battery_charge_fraction.tolist(),
            "max_wheel_speed_fraction": b.max_wheel_speed_fraction.tolist(),
            "magnetorquer_energy_J": b.outcome.magnetorquer_energy_J.tolist(),
            **{label: np.broadcast_to(v, (self.n,)).tolist() for label, v in b.terms.items()},
        }
        fail_t = b.outcome.failure_time_s.tolist()
        actions = self.engine.state.action.tolist()
        keys = list(cols)
        rows = zip(*cols.values(), strict=True)
        return [
            {"failure": FAILURES[c], "failure_time_s": fail_t[i] if c else None,
             "action": names[actions[i]], **dict(zip(keys, row, strict=True))}
            for i, (c, row) in enumerate(zip(codes, rows, strict=True))
        ]

    def state(self, i: int) -> SatState:
        """Copy ``i`` as a :class:`SatState`."""
        return sat_state(
            self.engine.state, i, self.mission.orbit.epoch_utc, self.plant.capacity_J,
            self.plant.wheel_max_speed,
        )
