"""The engine interface: what a physics back end implements so the env code is shared.

An engine simulates ``n`` copies of one mission in a :class:`~twin.state.BatchState` and is
driven by the env, the vector env and the baselines alike. Observation, reward, failure
bookkeeping and auto-reset live outside it, so a back end (:mod:`~twin.engines.native`,
:mod:`~twin.engines.basilisk`) only has to implement these members:

``n: int``
    Number of copies.
``state: BatchState``
    The current state of every copy (SI arrays, leading axis = copy). The engine updates it in
    place; callers copy what they keep.
``reset(index: np.ndarray, rngs: Sequence[np.random.Generator]) -> None``
    Draw fresh initial conditions for the copies in ``index`` (an integer array), copy
    ``index[j]`` from ``rngs[j]``, following ``mission.episode.initial`` and
    ``mission.battery.initial_charge``; set their ``t_s`` to 0 and ``action`` to -1.
``advance(action: np.ndarray) -> StepOutcome``
    Hold ``mission.actions[action[i]]`` on copy ``i`` for one decision interval and return the
    :class:`StepOutcome`: the first failure check that fired *inside* the interval (codes of
    :data:`twin.state.FAILURES`), when, and the energy terms the reward needs.
``set_state(i: int, state: SatState) -> None``
    Overwrite copy ``i`` (validation and the fidelity benchmark start from given states).

``twin.engines.make_engine(mission, n, duration_s)`` picks the engine ``mission.twin.engine``
names.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from twin.state import BatchState, SatState


@dataclass
class StepOutcome:
    """What happened in one decision interval, per copy.

    Attributes:
        failure: Failure code (0 alive; see :data:`twin.state.FAILURES`).
        failure_time_s: [s] Simulated time since reset at which the failure fired (NaN if none).
        magnetorquer_energy_J: [J] Energy the rods (or thrusters) used in the interval.
        slew_angle_rad: [rad] Attitude change the controller commanded in the interval.
    """

    failure: np.ndarray
    failure_time_s: np.ndarray
    magnetorquer_energy_J: np.ndarray
    slew_angle_rad: np.ndarray


class Engine(Protocol):
    """A physics back end for the twin (see the module docstring)."""

    n: int
    state: BatchState

    def reset(self, index: np.ndarray, rngs: Sequence[np.random.Generator]) -> None: ...

    def advance(self, action: np.ndarray) -> StepOutcome: ...

    def set_state(self, i: int, state: SatState) -> None: ...
