"""The approval rules (flight_bundle/approvals.py) against an independent oracle."""

from __future__ import annotations

import itertools

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from flight_bundle.approvals import REASONS, PendingDecisions, judge, judge_file
from schemas.bundle import AuthoritySettings
from schemas.update import Approval, ApprovalSettings

ACTIONS = ("drift", "charge", "desaturate")
AUTHORITY = AuthoritySettings(actions={"desaturate": "autonomous"})
SETTINGS = ApprovalSettings(max_lifetime_s=1000.0)
_ids = itertools.count(1)


def decision(cycle: int, action: str | None, t: float | None = None) -> dict:
    level = None if action is None else AUTHORITY.of(action)
    return {"cycle": cycle, "time_s": float(10 * cycle if t is None else t), "action": action,
            "authority": level,
            "approval": "none" if action is None else
            ("pending" if level == "recommend" else "autonomous")}


def table_of(actions: list[str | None], size: int) -> tuple[PendingDecisions, list[dict]]:
    table = PendingDecisions(size)
    decisions = [decision(i, a) for i, a in enumerate(actions)]
    for d in decisions:
        table.note(d)
    return table, decisions


def approval(d: dict, **kw) -> Approval:
    body = {"id": f"{next(_ids):016x}", "cycle": d["cycle"], "time_s": d["time_s"],
            "action": d["action"] or "drift", "operator": "alice",
            "expires_s": d["time_s"] + 500.0, **kw}
    return Approval.model_validate(body)


def run(a: Approval, table: PendingDecisions, now_s: float | None = None, seen=(),
        signer: str = "alice"):
    return judge(a, table=table, seen=set(seen), signer=signer, now_s=now_s,
                 authority=AUTHORITY, settings=SETTINGS)


def oracle(actions: list[str | None], k: int, size: int) -> str:
    """The expected verdict of a correct approval of decision ``k``, from the raw stream."""
    action = actions[k]
    if action is None or AUTHORITY.of(action) != "recommend":
        return "not_recommend" if action is not None else "unknown"
    pending = [i for i, a in enumerate(actions) if a is not None and
               AUTHORITY.of(a) == "recommend"]
    if k not in pending[-size:]:
        return "unknown"
    later = [a for a in actions[k + 1:] if a is not None]
    return "accepted" if all(a == action for a in later) else "stale"


streams = st.lists(st.sampled_from((*ACTIONS, None)), min_size=1, max_size=40)


@settings(max_examples=300, deadline=None)
@given(actions=streams, size=st.integers(1, 12), data=st.data())
def test_a_correct_approval_is_accepted_exactly_when_the_oracle_says(actions, size, data):
    table, decisions = table_of(actions, size)
    k = data.draw(st.integers(0, len(actions) - 1))
    d = decisions[k]
    if d["action"] is None:  # nothing was decided: approve what a ground could claim
        d = {**d, "action": "drift"}
    v = run(approval(d), table, now_s=decisions[-1]["time_s"])
    expected = oracle(actions, k, size)
    assert (v.reason or "accepted") == expected, (v, expected)
    assert v.accepted == (expected == "accepted")


@settings(max_examples=200, deadline=None)
@given(actions=streams, size=st.integers(1, 12), data=st.data())
def test_a_file_commands_each_standing_recommendation_at_most_once(actions, size, data):
    table, decisions = table_of(actions, size)
    ks = data.draw(st.lists(st.integers(0, len(actions) - 1), min_size=1, max_size=10))
    batch = [approval(decisions[k]) for k in ks if decisions[k]["action"] is not None]
    if not batch:
        return
    verdicts = judge_file(batch, table=table, seen=set(), signer="alice",
                          now_s=decisions[-1]["time_s"], authority=AUTHORITY, settings=SETTINGS)
    accepted = [v for v in verdicts if v.accepted]
    assert len(accepted) <= 1  # one current run, commanded once
    for v in accepted:
        assert table.get(v.approval.cycle)[2] == table.run
    first_ok = next((v for v in verdicts if oracle(actions, v.approval.cycle, size) ==
                     "accepted"), None)
    assert (first_ok is not None) == bool(accepted)
    assert all(v.reason in REASONS for v in verdicts if not v.accepted)
    assert len(table.commanded) == 0  # judging changes nothing


@settings(max_examples=200, deadline=None)
@given(now=st.floats(0, 2000), lifetime=st.floats(0, 2000))
def test_expiry_in_mission_time(now, lifetime):
    table, decisions = table_of(["charge"], 4)
    d = decisions[0]
    v = run(approval(d, expires_s=d["time_s"] + lifetime), table, now_s=now)
    if lifetime > SETTINGS.max_lifetime_s or now > d["time_s"] + lifetime:
        assert v.reason == "expired"
    else:
        assert v.accepted


def test_each_refusal_names_its_reason():
    table, decisions = table_of(["drift", "charge", "charge", "desaturate", "charge"], 8)
    last, now = decisions[-1], decisions[-1]["time_s"]
    ok = approval(last)
    assert run(ok, table, now).accepted
    assert run(ok, table, now, seen={ok.id}).reason == "duplicate"
    assert run(approval(last, operator="bob"), table, now).reason == "operator"
    assert run(approval(last, expires_s=now - 1, time_s=now - 2), table, now).reason == "expired"
    assert run(approval(last, expires_s=last["time_s"] + 1001), table, now).reason == "expired"
    assert run(approval(last, action="desaturate"), table, now).reason == "not_recommend"
    assert run(approval(last, cycle=99), table, now).reason == "unknown"
    assert run(approval(last, time_s=last["time_s"] + 0.01), table, now).reason == "mismatch"
    assert run(approval(last, time_s=last["time_s"] + 0.0004), table, now).accepted  # 1 ms steps
    assert run(approval(last, action="drift"), table, now).reason == "mismatch"
    stale = run(approval(decisions[2]), table, now)  # charge, then desaturate, then charge
    assert stale.reason == "stale" and "'charge'" in stale.why and "cycle 4" in stale.why
    table.mark_commanded(table.run, ok.id)
    again = run(approval(last), table, now)
    assert again.reason == "duplicate" and ok.id in again.why


def test_refused_records_supersede_nothing_and_the_table_is_bounded():
    table, decisions = table_of(["charge", None, None, "charge"], 2)
    assert run(approval(decisions[0]), table, 40.0).accepted  # same run across refusals
    table.note(decision(4, "charge"))
    assert run(approval(decisions[0]), table, 40.0).reason == "unknown"  # evicted (size 2)
    assert len(table) == 2
    table.resize(1)
    assert len(table) == 1 and table.get(4) is not None


@pytest.mark.parametrize("bad, match", [
    ({"expires_s": 5.0, "time_s": 10.0}, "before the decision"),
    ({"time_s": float("nan")}, "finite"),
    ({"operator": "../root"}, "not a plain name"),
    ({"id": "xyz"}, "id"),
])
def test_malformed_approvals_are_refused_by_the_schema(bad, match):
    body = {"id": "0" * 16, "cycle": 1, "time_s": 10.0, "action": "charge", "operator": "alice",
            "expires_s": 20.0, **bad}
    with pytest.raises(ValueError, match=match):
        Approval.model_validate(body)
