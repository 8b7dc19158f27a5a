"""Swap, health trial, rollback, restore: a bad update never stays, a good one survives restarts."""

from __future__ import annotations

import json

import numpy as np

from tests.flight_bundle.updates.kit import (
    FAST,
    drop,
    events,
    make,
    make_watcher,
    policy_files,
    record,
)


def test_health_check_failure_rolls_back_and_success_confirms(kit):
    runtime, watcher = make_watcher(kit)
    for t in range(5):
        runtime.cycle(record(10.0 * t))
    omega_x = kit["mission"].observation_spec.index("omega_BN_B[0]")
    npz, meta = policy_files(kit["mission"], blowup=(omega_x, 1.5))
    make("policy", {"policy.npz": npz, "policy.json": meta}, kit["bundle"], kit["keys"],
         kit["tmp"] / "p6", version=6)
    drop(kit["tmp"] / "p6", kit["exchange"])
    watcher.between_cycles()
    assert events(kit["tmp"] / "outbox", "update_accepted")
    runtime.cycle(record(60.0))  # healthy
    with np.errstate(all="ignore"):
        scale = np.degrees(kit["mission"].observation_spec.components[omega_x].scale)
        runtime.cycle(record(70.0, rate_x_deg_s=4.0 * scale))  # 4 x scale: the logits overflow
    rb = events(kit["tmp"] / "outbox", "update_rolled_back")
    assert len(rb) == 1 and "non-finite" in rb[0]["detail"]["reason"]
    assert rb[0]["detail"]["restored"] == "bundle"
    assert runtime.parts.policy is runtime.bundle.policy
    # a good one is confirmed after health_cycles cycles
    npz, meta = policy_files(kit["mission"], seed=7)
    make("policy", {"policy.npz": npz, "policy.json": meta}, kit["bundle"], kit["keys"],
         kit["tmp"] / "p7", version=7)
    drop(kit["tmp"] / "p7", kit["exchange"])
    watcher.between_cycles()
    for t in range(FAST.health_cycles):
        runtime.cycle(record(100.0 + t))
    assert [e["detail"]["version"] for e in events(kit["tmp"] / "outbox", "update_confirmed")] == [7]
    assert watcher.state.trial is None and watcher.state.active["policy"].version == 7


def test_restart_restores_committed_version_and_rolls_back_a_crash_looping_trial(kit):
    runtime, watcher = make_watcher(kit)
    npz, meta = policy_files(kit["mission"], seed=8)
    make("policy", {"policy.npz": npz, "policy.json": meta}, kit["bundle"], kit["keys"],
         kit["tmp"] / "p8", version=8)
    drop(kit["tmp"] / "p8", kit["exchange"])
    watcher.between_cycles()
    new_probs = runtime.parts.policy.probs(np.zeros(runtime.parts.policy.observation_size))
    # restart 1 (allowed): comes up on v8, trial continues
    runtime, watcher = make_watcher(kit)
    assert watcher.state.active["policy"].version == 8 and watcher.state.trial.restarts == 1
    np.testing.assert_array_equal(
        runtime.parts.policy.probs(np.zeros(runtime.parts.policy.observation_size)), new_probs)
    # restart 2 while still on trial: rolled back to the bundle's own policy
    runtime, watcher = make_watcher(kit)
    assert "policy" not in watcher.state.active and watcher.state.trial is None
    rb = events(kit["tmp"] / "outbox", "update_rolled_back")
    assert rb and "restarted 2 time(s)" in rb[-1]["detail"]["reason"]
    assert runtime.parts.policy.probs(np.zeros(runtime.parts.policy.observation_size)).tolist() \
        == runtime.bundle.policy.probs(np.zeros(runtime.bundle.policy.observation_size)).tolist()


def test_config_update_limits_reach_the_intake_and_survive_a_restart(kit):
    runtime, watcher = make_watcher(kit)
    new = FAST.model_copy(update={"health_cycles": 5, "max_entries": 6})
    cfg = {"updates": new.model_dump(mode="json")}
    make("config", {"runtime_config.json": json.dumps(cfg).encode()}, kit["bundle"],
         kit["keys"], kit["tmp"] / "c1", version=1)
    drop(kit["tmp"] / "c1", kit["exchange"])
    watcher.between_cycles()
    assert watcher.limits == new and watcher.intake.limits == new
    runtime, watcher = make_watcher(kit)  # a restart while the config is on trial
    assert watcher.state.trial.restarts == 1
    assert watcher.limits == new and watcher.intake.limits == new
    for t in range(new.health_cycles):
        runtime.cycle(record(float(t)))
    confirmed = events(kit["tmp"] / "outbox", "update_confirmed")
    assert [e["detail"]["version"] for e in confirmed] == [1]
    assert confirmed[0]["detail"]["reason"] == f"{new.health_cycles} healthy cycles"


def test_translator_refusing_what_the_previous_one_accepts_is_rolled_back(kit):
    runtime, watcher = make_watcher(kit)
    for t in range(4):  # recent telemetry carries both names, so the dry run passes
        runtime.cycle({**record(float(t)), "RW_SPEED_1": 1200.0})
    cfg = kit["mission"].translator_config.model_dump(mode="json")
    for col in cfg["columns"]:
        if col["column"] == "RW1_SPEED":
            col["column"] = "RW_SPEED_1"
    make("translator", {"translator.json": json.dumps(cfg).encode()}, kit["bundle"],
         kit["keys"], kit["tmp"] / "t1", version=1)
    drop(kit["tmp"] / "t1", kit["exchange"])
    watcher.between_cycles()
    assert events(kit["tmp"] / "outbox", "update_accepted")
    runtime.cycle(record(10.0))  # only the old name: the new translator refuses it
    rb = events(kit["tmp"] / "outbox", "update_rolled_back")
    assert len(rb) == 1 and rb[0]["detail"]["restored"] == "bundle"
    assert "refuses a record the previous one accepts" in rb[0]["detail"]["reason"]
    assert runtime.parts.translator.config == runtime.bundle.translator
    assert runtime.cycle(record(20.0)).decision["action"] is not None
