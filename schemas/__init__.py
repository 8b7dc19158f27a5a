"""Pydantic models and contracts shared by every part of the pipeline.

Onboard code imports only the unit-free modules (``errors``, ``specs``, ``bundle``, ``packet``,
``update``); the mission model and its unit parsing need unyt and live in ``mission`` and
``quantity``. Names are resolved lazily so ``import schemas`` costs nothing onboard.
"""

from __future__ import annotations

from typing import Any

__all__ = ["MissionConfig", "load_mission"]


def __getattr__(name: str) -> Any:
    if name == "MissionConfig":
        from schemas.mission import MissionConfig

        return MissionConfig
    if name == "load_mission":
        from schemas.loader import load_mission

        return load_mission
    raise AttributeError(f"module 'schemas' has no attribute {name!r}")
