"""The twin's physics back ends and the factory that picks one from the mission file.

The :class:`~twin.engines.base.Engine` protocol lives in :mod:`twin.engines.base`; the
implementations (:mod:`~twin.engines.native`, :mod:`~twin.engines.basilisk`) import it, and
only this factory imports them.
"""

from __future__ import annotations

from schemas.errors import ConfigError, Problem
from schemas.mission import MissionConfig
from twin.engines.base import Engine


def make_engine(mission: MissionConfig, n: int, duration_s: float) -> Engine:
    """The engine ``mission.twin.engine`` names, simulating ``n`` copies."""
    if mission.twin.engine == "native":
        from twin.engines.native import NativeEngine

        return NativeEngine(mission, n, duration_s)
    if mission.twin.engine == "basilisk":
        from twin.engines.basilisk.engine import BasiliskEngine

        return BasiliskEngine(mission, n, duration_s)
    raise ConfigError(
        [
            Problem(
                f"mission {mission.name!r}",
                "twin.engine",
                f"unknown engine {mission.twin.engine!r}; expected native or basilisk",
            )
        ]
    )


__all__ = ["make_engine"]
