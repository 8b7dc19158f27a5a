"""The trust criteria: each one failing alone, the demotion flags, the evidence hash."""

from __future__ import annotations

import pytest

from pipeline.ops.criteria import DAY_S, Evidence, Outcome, Review, evaluate, evidence_hash
from schemas.trust import ActionTrust, DemoteWhen

CRITERIA = ActionTrust(min_reviewed=10, min_agreement=0.9,
                       max_rejections_last={"count": 0, "window": "2 day"},
                       min_days_recommend=5, requires_gate=True)


def reviews(n: int, rejected_at=(), overridden_at=(), start_s=0.0, step_s=300.0):
    out = []
    for i in range(n):
        v = "rejected" if i in rejected_at else "overridden" if i in overridden_at else "approved"
        out.append(Review(i + 1, 7, start_s + i * step_s, i, v))
    return tuple(out)


def good(**changes) -> Evidence:
    base = dict(action="drift", phase="recommend", latest_s=10 * DAY_S, phase_start_s=0.0,
                reviews=reviews(20, start_s=9 * DAY_S), outcomes=(), gate_passed=True)
    base.update(changes)
    return Evidence(**base)


def failing(status) -> list[str]:
    return [c.name for c in status.criteria if not c.holds]


def test_all_criteria_hold():
    s = evaluate(good(), CRITERIA, DemoteWhen())
    assert s.eligible and failing(s) == [] and s.missing == []


@pytest.mark.parametrize(("name", "evidence"), [
    ("min_reviewed", good(reviews=reviews(9, start_s=9 * DAY_S))),
    # 3 of 20 overridden: agreement 0.85; overridden ones are no rejections (window holds)
    ("min_agreement", good(reviews=reviews(20, overridden_at=(1, 2, 3), start_s=9 * DAY_S))),
    # one old rejection keeps agreement at 0.95 but is inside the 2-day window
    ("max_rejections_last", good(reviews=reviews(20, rejected_at=(5,), start_s=9 * DAY_S))),
    ("min_days_recommend", good(phase_start_s=6 * DAY_S)),
    ("requires_gate", good(gate_passed=None)),
])
def test_each_criterion_fails_alone(name, evidence):
    s = evaluate(evidence, CRITERIA, DemoteWhen())
    assert failing(s) == [name]
    assert not s.eligible
    assert s.missing and s.missing[0].startswith(name + ": ")


def test_a_rejection_outside_the_window_does_not_count():
    ev = good(reviews=reviews(20, rejected_at=(0,), start_s=1 * DAY_S))
    assert evaluate(ev, CRITERIA, DemoteWhen()).eligible


def test_what_is_missing_says_how_far():
    s = evaluate(good(reviews=reviews(4, start_s=9 * DAY_S)), CRITERIA, DemoteWhen())
    assert "6 more reviewed recommendations" in " ".join(s.missing)
    s = evaluate(good(reviews=reviews(20, overridden_at=(1, 2, 3), start_s=9 * DAY_S)),
                 CRITERIA, DemoteWhen())
    # (17 + k) / (20 + k) >= 0.9 -> k >= 10
    assert "10 approvals in a row" in " ".join(s.missing)
    s = evaluate(good(gate_passed=False), CRITERIA, DemoteWhen())
    assert "failed its validation gate" in " ".join(s.missing)


def test_no_criteria_never_eligible():
    s = evaluate(good(), None, DemoteWhen())
    assert not s.eligible and "trust.actions" in s.missing[0]


def test_demotion_flags():
    d = DemoteWhen(battery_below=0.2, wheel_above=0.9, rejection_streak=3)
    assert evaluate(good(), CRITERIA, d).demote_flags == ()
    low = good(outcomes=(Outcome(1, 100.0, 0.15, 0.5), Outcome(2, 400.0, 0.5, 0.95)))
    flags = evaluate(low, CRITERIA, d).demote_flags
    assert len(flags) == 2 and "battery 0.150 < 0.2" in flags[0] and "wheel 0.950 > 0.9" in flags[1]
    streak = good(reviews=reviews(20, rejected_at=(17, 18, 19), start_s=9 * DAY_S))
    assert "3 rejections in a row" in evaluate(streak, CRITERIA, d).demote_flags[0]
    broken = good(reviews=reviews(20, rejected_at=(16, 17, 19), start_s=9 * DAY_S))
    assert evaluate(broken, CRITERIA, d).demote_flags == ()


def test_evidence_hash_covers_rows_and_criteria():
    base = evidence_hash(good(), CRITERIA)
    assert base == evidence_hash(good(), CRITERIA)
    assert base != evidence_hash(good(reviews=reviews(20, rejected_at=(19,), start_s=9 * DAY_S)),
                                 CRITERIA)
    assert base != evidence_hash(good(), CRITERIA.model_copy(update={"min_reviewed": 11}))
    assert base != evidence_hash(good(latest_s=11 * DAY_S), CRITERIA)


def test_a_tally_gives_the_same_verdicts_as_the_rows():
    from pipeline.ops.criteria import STREAK_MAX

    for ev in (good(), good(reviews=reviews(20, rejected_at=(5, 17, 18, 19), start_s=9 * DAY_S)),
               good(reviews=reviews(9, overridden_at=(2,), start_s=9 * DAY_S))):
        fast = good(reviews=(), tally=ev.counted(), phase_start_s=ev.phase_start_s)
        a, b = evaluate(ev, CRITERIA, DemoteWhen()), evaluate(fast, CRITERIA, DemoteWhen())
        assert a.criteria == b.criteria and a.demote_flags == b.demote_flags
        assert a.counts == b.counts and b.evidence_hash == "" and len(a.evidence_hash) == 64
    assert len(good(reviews=reviews(100)).counted().last_verdicts) == STREAK_MAX


def test_the_scripted_operator_rejects_its_declared_share_the_same_way_twice():
    from pipeline.ops.scripted import ScriptedOperator

    op = ScriptedOperator("alice", {"charge": 0.1}, seed=4)
    probs = {"drift": 0.2, "charge": 0.7, "desaturate": 0.1}
    verdicts = [op.verdict(c, "charge", probs) for c in range(5000)]
    share = sum(not v.approve for v in verdicts) / len(verdicts)
    assert 0.08 < share < 0.12
    assert all(v.command == "drift" for v in verdicts if not v.approve)  # the runner-up
    assert verdicts == [op.verdict(c, "charge", probs) for c in range(5000)]
    assert all(op.verdict(c, "drift", probs).approve for c in range(500))
    with pytest.raises(Exception, match="share in"):
        ScriptedOperator("x", {"charge": 1.5})
