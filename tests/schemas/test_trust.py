"""The mission file's trust: section."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from schemas.trust import ActionTrust, Trust


def test_windows_take_units_and_round_trip():
    t = ActionTrust.model_validate({"max_rejections_last": {"count": 1, "window": "14 day"}})
    assert t.max_rejections_last.window == 14 * 86400.0
    assert ActionTrust.model_validate(t.model_dump(mode="json")) == t


@pytest.mark.parametrize(("value", "text"), [
    ({"max_rejections_last": {"window": 14}}, "no unit"),
    ({"max_rejections_last": {"window": "14 kg"}}, "time"),
    ({"min_agreement": 1.5}, "less than or equal to 1"),
    ({"min_reviewd": 3}, "min_reviewd"),
])
def test_bad_criteria_name_the_field(value, text):
    with pytest.raises(ValidationError, match=text):
        ActionTrust.model_validate(value)


def test_trust_names_only_the_missions_actions(lime_path):
    from schemas.loader import compose, load_mission
    from schemas.mission import MissionConfig

    data = compose(lime_path)
    data["trust"] = {"actions": {"drfit": {"min_reviewed": 3}}}
    with pytest.raises(ValidationError, match=r"trust.actions.drfit: no action 'drfit'"):
        MissionConfig.model_validate(data)
    assert isinstance(load_mission(lime_path).trust, Trust)
