"""Approval files through the update watcher: signature, rules, replay, acknowledgements."""

from __future__ import annotations

import json

import pytest

from tests.flight_bundle.updates.approval_kit import (
    approval_kit,
    approve,
    operator_key,
    run_cycles,
    send,
    send_unchecked,
    watcher_for,
)
from tests.flight_bundle.updates.kit import Clock, drop, events, make, policy_files


@pytest.fixture
def akit(tmp_path, lime):
    return approval_kit(tmp_path, lime)


def _scan(watcher, clock):
    clock.t += 1.0
    watcher.between_cycles()


def _refusals(outbox):
    return [e["detail"] for e in events(outbox, "approval_refused")]


def test_approved_decision_is_commanded_naming_who_approved(akit):
    clock = Clock()
    runtime, watcher = watcher_for(akit, clock)
    decisions = run_cycles(runtime, 5)
    d = decisions[-1]
    assert d["approval"] == "pending"
    a = approve(d, "alice")
    send(akit, [a], "alice")
    _scan(watcher, clock)
    out = akit["tmp"] / "outbox"
    [cmd] = [e for e in events(out, "command")]
    assert cmd["detail"] == {"cycle": d["cycle"], "action": d["action"],
                             "action_index": d["action_index"], "approved_by": "alice",
                             "approval": a.id, "decided_s": d["time_s"]}
    [ack] = events(out, "update_accepted")
    assert ack["detail"]["kind"] == "approval" and ack["detail"]["approved"] == 1
    assert ack["detail"]["operator"] == "alice" and ack["detail"]["moved_to"].startswith("archive/")
    # for the bus computer: the command as the runtime stamped it (the outbox's line carries
    # mission time, the runtime's stamp as clock_s)
    assert cmd["time_s"] == d["time_s"]
    sent = {k: v for k, v in cmd.items() if k != "clock_s"} | {"time_s": cmd["clock_s"]}
    assert list(runtime.outgoing) == [sent]
    from flight_bundle.recommend import approved_text

    assert approved_text(cmd) == (f"cycle {d['cycle']} t={d['time_s']:g} s: COMMANDED (approved "
                                  f"by alice, approval {a.id}) {d['action']}")
    assert runtime.stats.approved == 1 and runtime.stats.commands == 1


def test_a_pass_of_approvals_with_each_refusal_acknowledged_with_why(akit):
    clock = Clock()
    runtime, watcher = watcher_for(akit, clock)
    decisions = run_cycles(runtime, 6, dt=0.5)  # so close that the policy keeps its choice
    last = decisions[-1]
    assert all(d["action"] == last["action"] for d in decisions)  # one standing recommendation
    good = approve(last)
    batch = [
        good,
        approve(decisions[-2]),  # the same standing recommendation: commanded once only
        approve(last, cycle=last["cycle"] + 50),  # no such decision
        approve(last, time_s=last["time_s"] + 5.0, expires_s=last["time_s"] + 600),
        approve(last, action="desaturate" if last["action"] != "desaturate" else "charge"),
        approve(last, time_s=last["time_s"] - 1.0, expires_s=last["time_s"] - 0.5),
        approve(last, operator="bob"),  # signed by alice
    ]
    send_unchecked(akit, batch, "alice")  # the ground would refuse bob's approval in it
    _scan(watcher, clock)
    out = akit["tmp"] / "outbox"
    assert [e["detail"]["approval"] for e in events(out, "command")] == [good.id]
    reasons = {r["approval"]: r["reason"] for r in _refusals(out)}
    assert [reasons[a.id] for a in batch[1:]] == [
        "duplicate", "unknown", "mismatch", "mismatch", "expired", "operator"]
    [ack] = events(out, "update_accepted")
    assert ack["detail"]["approved"] == 1 and ack["detail"]["refused"] == 6
    assert "duplicate 1" in ack["detail"]["reason"] and "mismatch 2" in ack["detail"]["reason"]
    why = {r["approval"]: r["why"] for r in _refusals(out)}
    assert f"cycle {last['cycle'] + 50}" in why[batch[2].id]
    assert "signed by 'alice'" in why[batch[6].id]


def test_expired_approval_is_refused(akit):
    clock = Clock()
    runtime, watcher = watcher_for(akit, clock)
    d = run_cycles(runtime, 3)[0]
    a = approve(d, expires_in_s=5.0)  # the runtime has seen 20 s more since
    send(akit, [a])
    _scan(watcher, clock)
    out = akit["tmp"] / "outbox"
    [r] = _refusals(out)
    assert r["reason"] == "expired" and "expired at mission time" in r["why"]
    assert not events(out, "command")
    [ack] = events(out, "update_rejected")  # nothing approved: the file goes to rejected/
    assert ack["detail"]["moved_to"].startswith("rejected/")


def test_superseded_decision_is_refused_as_stale(akit):
    clock = Clock()
    runtime, watcher = watcher_for(akit, clock)
    d = run_cycles(runtime, 2)[-1]
    other = next(a for a in runtime.parts.policy.action_names if a != d["action"])
    runtime.pending.note({**d, "cycle": d["cycle"] + 1, "time_s": d["time_s"] + 10,
                          "action": other})  # a newer decision recommends another action
    send(akit, [approve(d)])
    _scan(watcher, clock)
    [r] = _refusals(akit["tmp"] / "outbox")
    assert r["reason"] == "stale" and repr(other) in r["why"]


def test_replay_is_refused_also_after_a_restart(akit):
    clock = Clock()
    runtime, watcher = watcher_for(akit, clock)
    d = run_cycles(runtime, 2)[-1]
    a = approve(d)
    first = send(akit, [a], name="pass-1")
    _scan(watcher, clock)
    out = akit["tmp"] / "outbox"
    assert len(events(out, "command")) == 1
    [archived] = [p for p in (akit["exchange"] / "archive").glob("*pass-1") if p.is_dir()]
    drop(archived, akit["exchange"], name="pass-1-again")  # the same signed file again
    _scan(watcher, clock)
    [rej] = events(out, "update_rejected")
    assert "processed before" in rej["detail"]["reason"] and "pass-1" in rej["detail"]["reason"]
    send(akit, [a], name="pass-1-resigned")  # the same approval id in a new file
    _scan(watcher, clock)
    assert _refusals(out)[-1]["reason"] == "duplicate"
    # a restart keeps the ids and the file ids (the state directory)
    runtime2, watcher2 = watcher_for(akit, clock)
    run_cycles(runtime2, 2)
    drop(archived, akit["exchange"], name="pass-1-after-restart")
    _scan(watcher2, clock)
    assert "processed before" in events(out, "update_rejected")[-1]["detail"]["reason"]
    assert a.id in watcher2._seen_ids
    assert len(events(out, "command")) == 1
    assert not first.exists()


def test_wrong_keys_are_refused(akit, tmp_path):
    from pipeline.signing import operator_keygen, sign_update
    from schemas.errors import UpdateError

    clock = Clock()
    runtime, watcher = watcher_for(akit, clock)
    d = run_cycles(runtime, 2)[-1]
    # the ground refuses to sign with a key no operator holds (the mission's update key)
    with pytest.raises(UpdateError, match="no operator's approval key"):
        send(akit, [approve(d)], key=akit["keys"])
    # forced past the ground's check, the satellite refuses it too
    from schemas.update import ApprovalSettings

    body = json.dumps({"approvals": [approve(d).model_dump(mode="json")]}).encode()
    operator_keygen(tmp_path / "rogue", "alice")  # a key of the same name the bundle never saw
    for signer, name in ((akit["keys"], "by-update-key"),
                         (tmp_path / "rogue" / "operators" / "alice.secret", "by-rogue")):
        out = tmp_path / "uplink" / name
        sign_update("approval", {"approvals.json": body}, bundle=akit["bundle"], key=signer,
                    out_dir=out, version=1, check=False,
                    operators=ApprovalSettings(operators=_as_operator(signer)))
        drop(out, akit["exchange"])
    _scan(watcher, clock)
    _scan(watcher, clock)
    rejected = events(akit["tmp"] / "outbox", "update_rejected")
    assert len(rejected) == 2
    assert all("no operator's approval key" in r["detail"]["reason"] for r in rejected)
    assert not events(akit["tmp"] / "outbox", "command")


def _as_operator(secret):
    """An approval settings entry for any key (to get past the ground's check)."""
    from pipeline.signing import load_signing_key
    from schemas.update import OperatorKey

    sk = load_signing_key(secret)
    return {"x": OperatorKey(public_key=bytes(sk.verify_key).hex())}


def test_altered_approval_file_is_refused(akit):
    clock = Clock()
    runtime, watcher = watcher_for(akit, clock)
    d = run_cycles(runtime, 2)[-1]
    a = approve(d)
    entry = send(akit, [a], name="tampered")
    path = entry / "approvals.json"
    forged = a.id[0].translate(str.maketrans("0123456789abcdef", "123456789abcdef0")) + a.id[1:]
    text = path.read_text()
    path.write_text(text.replace(a.id, forged))  # same size, another approval id
    _scan(watcher, clock)
    [rej] = events(akit["tmp"] / "outbox", "update_rejected")
    assert "altered after signing" in rej["detail"]["reason"]
    assert not events(akit["tmp"] / "outbox", "command")


def test_too_many_approvals_in_one_file_refuse_the_file_whole(akit):
    from pipeline.signing import sign_update
    from schemas.errors import UpdateError
    from schemas.update import ApprovalSettings

    clock = Clock()
    runtime, watcher = watcher_for(akit, clock)
    decisions = run_cycles(runtime, 3)
    cap = runtime.parts.approvals.max_per_file
    batch = [approve(decisions[-1]) for _ in range(cap + 1)]
    with pytest.raises(UpdateError, match="too_many"):  # the ground says so before signing
        send(akit, batch)
    body = json.dumps({"approvals": [a.model_dump(mode="json") for a in batch]}).encode()
    out = akit["tmp"] / "uplink" / "flood"
    settings = ApprovalSettings.model_validate(
        {**runtime.parts.approvals.model_dump(mode="json"), "max_per_file": cap + 1})
    sign_update("approval", {"approvals.json": body}, bundle=akit["bundle"],
                key=operator_key(akit, "alice"), out_dir=out, version=1, operators=settings)
    drop(out, akit["exchange"])
    _scan(watcher, clock)
    out_dir = akit["tmp"] / "outbox"
    [rej] = events(out_dir, "update_rejected")
    assert "too_many" in rej["detail"]["reason"] and "none applied" in rej["detail"]["reason"]
    assert not events(out_dir, "command") and not _refusals(out_dir)


def test_approval_for_an_autonomous_action_is_refused(akit):
    from pipeline.signing import authority_update, make_config_update
    from schemas.update import ActionPhase

    clock = Clock()
    runtime, watcher = watcher_for(akit, clock)
    d = run_cycles(runtime, 2)[-1]
    evidence = "ab" * 32
    config = authority_update({d["action"]: ActionPhase(phase="autonomous", evidence=evidence)})
    make_config_update(config, bundle=akit["bundle"], key=akit["keys"],
                       out_dir=akit["tmp"] / "promote", version=5)
    drop(akit["tmp"] / "promote", akit["exchange"])
    _scan(watcher, clock)
    out = akit["tmp"] / "outbox"
    [ack] = events(out, "update_accepted")
    authority = json.loads(ack["detail"]["authority"])
    assert authority[d["action"]] == {"authority": "autonomous", "phase": 6,
                                      "evidence": evidence[:16]}
    send(akit, [approve(d)])  # approved while it was a recommendation; promoted since
    _scan(watcher, clock)
    [r] = _refusals(out)
    assert r["reason"] == "not_recommend" and "autonomous" in r["why"]


def test_approvals_are_taken_while_an_update_is_on_trial(akit):
    clock = Clock()
    runtime, watcher = watcher_for(akit, clock)
    run_cycles(runtime, 2)
    npz, meta = policy_files(akit["mission"], seed=0)
    make("policy", {"policy.npz": npz, "policy.json": meta}, akit["bundle"], akit["keys"],
         akit["tmp"] / "p2", version=2)
    drop(akit["tmp"] / "p2", akit["exchange"])
    _scan(watcher, clock)
    assert watcher.swapper.on_trial
    d = run_cycles(runtime, 1, t0=100.0)[-1]
    assert watcher.swapper.on_trial
    send(akit, [approve(d)])
    _scan(watcher, clock)
    assert [e["detail"]["approved_by"] for e in events(akit["tmp"] / "outbox", "command")] == \
        ["alice"]


def test_an_operator_added_by_a_config_update_may_approve(akit, tmp_path):
    from pipeline.signing import make_config_update, operator_keygen
    from schemas.update import ApprovalSettings, OperatorKey, RuntimeConfigUpdate

    clock = Clock()
    runtime, watcher = watcher_for(akit, clock)
    operator_keygen(akit["keys"], "carol")
    carol = akit["keys"] / "operators" / "carol.json"
    operators = {**runtime.parts.approvals.operators,
                 "carol": OperatorKey(public_key=json.loads(carol.read_text())["public_key"])}
    settings = ApprovalSettings(operators=operators)
    make_config_update(RuntimeConfigUpdate(approvals=settings), bundle=akit["bundle"],
                       key=akit["keys"], out_dir=tmp_path / "add-carol", version=7)
    drop(tmp_path / "add-carol", akit["exchange"])
    _scan(watcher, clock)
    assert "carol" in runtime.parts.approvals.operators
    d = run_cycles(runtime, 2, t0=500.0)[-1]
    send(akit, [approve(d, "carol")], "carol", operators=settings)
    _scan(watcher, clock)
    [cmd] = events(akit["tmp"] / "outbox", "command")
    assert cmd["detail"]["approved_by"] == "carol"


def test_phases_must_agree_with_authority_and_name_known_actions(akit):
    from pipeline.signing import make_config_update, make_update
    from schemas.errors import UpdateError
    from schemas.update import ActionPhase, RuntimeConfigUpdate

    with pytest.raises(ValueError, match="they must agree"):
        RuntimeConfigUpdate.model_validate({
            "authority": {"actions": {"charge": "recommend"}},
            "phases": {"charge": {"phase": "autonomous"}}})
    with pytest.raises(ValueError, match="needs authority"):
        RuntimeConfigUpdate(phases={"charge": ActionPhase(phase="recommend")})
    with pytest.raises(ValueError, match="evidence"):
        ActionPhase(phase="autonomous", evidence="not-a-hash")
    bad = RuntimeConfigUpdate.model_validate({
        "authority": {"actions": {"warp": "autonomous"}},
        "phases": {"warp": {"phase": "autonomous"}}})
    with pytest.raises(UpdateError, match="unknown actions"):
        make_config_update(bad, bundle=akit["bundle"], key=akit["keys"],
                           out_dir=akit["tmp"] / "bad")
    # signed past the ground's check, the satellite refuses it with the same reason
    src = akit["tmp"] / "rc.json"
    src.write_text(bad.model_dump_json(exclude_none=True))
    make_update("config", [src], bundle=akit["bundle"], key=akit["keys"],
                out_dir=akit["tmp"] / "bad-signed", version=3, check=False)
    clock = Clock()
    runtime, watcher = watcher_for(akit, clock)
    drop(akit["tmp"] / "bad-signed", akit["exchange"])
    _scan(watcher, clock)
    [rej] = events(akit["tmp"] / "outbox", "update_rejected")
    assert "unknown actions ['warp']" in rej["detail"]["reason"]


def test_a_failing_state_commit_commands_nothing_and_the_file_can_be_resent(akit, monkeypatch):
    import errno
    import os

    import flight_bundle.updates.store as store_module

    clock = Clock()
    runtime, watcher = watcher_for(akit, clock)
    d = run_cycles(runtime, 2)[-1]
    a = approve(d)
    up = akit["tmp"] / "uplink" / "full-disk"
    from pipeline.ops.approvals import make_approvals

    make_approvals(akit["bundle"], [a], operator_key(akit, "alice"), up)
    real = store_module.replace_at

    def full(*_args):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(store_module, "replace_at", full)
    drop(up, akit["exchange"])
    _scan(watcher, clock)
    out = akit["tmp"] / "outbox"
    [rej] = events(out, "update_rejected")
    assert "cannot commit the update state" in rej["detail"]["reason"]
    assert "nothing recorded (send it again)" in rej["detail"]["reason"]
    assert not events(out, "command") and not watcher.state.approval_ids
    monkeypatch.setattr(store_module, "replace_at", real)
    drop(up, akit["exchange"], name="full-disk-resent")
    _scan(watcher, clock)
    assert [e["detail"]["approval"] for e in events(out, "command")] == [a.id]
