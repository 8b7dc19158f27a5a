"""Contract: every mission file in missions/ validates, and its specs are consistent."""

from __future__ import annotations

import pytest

from schemas.loader import load_mission
from tests.conftest import MISSIONS

MISSION_FILES = sorted(MISSIONS.glob("*.yaml"))


def test_there_are_missions():
    assert {p.stem for p in MISSION_FILES} >= {"lime", "sixu"}


@pytest.mark.parametrize("path", MISSION_FILES, ids=lambda p: p.stem)
def test_mission_validates(path):
    m = load_mission(path)
    assert m.name
    assert len(m.action_spec.names) == len(set(m.action_spec.names))
    assert m.observation_spec.size == len(set(m.observation_spec.names))
    assert {c.column for c in m.translator_config.columns} == set(m.telemetry.columns)
