"""Shared fixtures: the project's missions."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MISSIONS = ROOT / "missions"


@pytest.fixture(scope="session")
def lime_path() -> Path:
    return MISSIONS / "lime.yaml"


@pytest.fixture(scope="session")
def lime(lime_path):
    from schemas.loader import load_mission

    return load_mission(lime_path)
