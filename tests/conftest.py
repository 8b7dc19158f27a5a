"""Shared fixtures: paths to the project's missions and the shared reference data."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
MISSIONS = ROOT / "missions"
SHARED = ROOT.parent / "shared"


@pytest.fixture(scope="session")
def lime_path() -> Path:
    return MISSIONS / "lime.yaml"


@pytest.fixture(scope="session")
def lime(lime_path):
    from schemas.loader import load_mission

    return load_mission(lime_path)
