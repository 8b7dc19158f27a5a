"""pipeline emulate --phase 5: a scripted operator, the ledger, promotion and demotion, end to end."""

from __future__ import annotations

import pytest

from schemas.trust import Trust

pytestmark = pytest.mark.slow


def test_a_short_campaign_promotes_an_action_and_demotes_it(tmp_path, lime):
    from pipeline.ops.ledger import Ledger
    from pipeline.ops.scripted import ScriptedOperator
    from pipeline.phase5 import phase5
    from tests.pipeline.ops.conftest import make_bundle

    easy = {"min_reviewed": 10, "min_agreement": 0.98, "min_days_recommend": 0.4,
            "max_rejections_last": {"count": 0, "window": "1 day"}}
    mission = lime.model_copy(update={"trust": Trust(actions={"drift": easy, "charge": easy})})
    bundle = make_bundle(tmp_path, mission, tmp_path / "keys", trained=True)
    # the operator rejects a share of every charge: charge cannot meet its criteria
    operator = ScriptedOperator("alice", {"charge": 0.3}, seed=1)
    r = phase5(mission, bundle, tmp_path / "work", ops_dir=tmp_path / "ops",
               key=tmp_path / "keys", operator=operator, seed=3, days=0.5, pass_every=24,
               after_days=0.25)
    assert r["failure"] is None and r["mission_days"] == pytest.approx(1.0)
    before = {s["action"]: s for s in r["before_promotion"]}
    assert not before["charge"]["eligible"] and before["charge"]["counts"]["rejected"] > 0
    assert not before["desaturate"]["eligible"]  # no trust entry
    assert r["promoted"]["action"] == "drift" and before["drift"]["eligible"]
    # approvals travelled onboard and came back as commands; nothing autonomous before
    assert sum(r["approved_commands"].values()) > 0
    assert r["commanded_autonomously"]["campaign"] == {}
    assert r["commanded_autonomously"]["promoted"].get("drift", 0) > 0
    assert set(r["commanded_autonomously"]["promoted"]) == {"drift"}  # the others still wait
    acks = list(r["acks"].values())
    assert [a["phase"] for a in acks] == ["autonomous", "recommend"]
    assert all(a["ack"] == "update_confirmed" for a in acks)
    # after the demotion at most the cycles before the update was taken
    assert r["commanded_autonomously"]["demoted"].get("drift", 0) <= 3
    led = Ledger.open(tmp_path / "ops")
    counts = led.counts()
    assert counts["decisions"] == r["steps"] and counts["promotions"] == 2
    assert counts["rejections"] == r["reviews"]["rejected"] > 0
    assert counts["approvals"] >= sum(r["approved_commands"].values())
    assert led.pending() == []  # the last pass reviewed everything that came down
