"""Validation of a ready update: structural checks and the dry run refuse what would misbehave."""

from __future__ import annotations

import json

from tests.flight_bundle.updates.kit import (
    FAST,
    drop,
    events,
    make,
    make_watcher,
    policy_files,
    record,
)


def test_policy_passing_its_hash_but_failing_the_dry_run_is_rejected(kit):
    runtime, watcher = make_watcher(kit)
    for t in range(5):
        runtime.cycle(record(10.0 * t))
    npz, meta = policy_files(kit["mission"], seed=5, corrupt=True)
    make("policy", {"policy.npz": npz, "policy.json": meta}, kit["bundle"], kit["keys"],
         kit["tmp"] / "p5", version=5, check=False)
    drop(kit["tmp"] / "p5", kit["exchange"])
    watcher.between_cycles()
    rej = events(kit["tmp"] / "outbox", "update_rejected")
    assert len(rej) == 1 and "non-finite action probabilities" in rej[0]["detail"]["reason"]
    assert runtime.parts.version == runtime.bundle.manifest.bundle_version
    assert watcher.state.last_version("policy") == 5  # consumed: never tried again


def test_config_update_changes_authority_and_unknown_action_is_rejected(kit):
    runtime, watcher = make_watcher(kit)
    cfg = {"authority": {"default": "recommend", "actions": {"charge": "autonomous"}}}
    make("config", {"runtime_config.json": json.dumps(cfg).encode()}, kit["bundle"],
         kit["keys"], kit["tmp"] / "c1", version=1)
    drop(kit["tmp"] / "c1", kit["exchange"])
    watcher.between_cycles()
    assert runtime.parts.authority.of("charge") == "autonomous"
    bad = {"authority": {"default": "recommend", "actions": {"fire_thrusters": "autonomous"}}}
    make("config", {"runtime_config.json": json.dumps(bad).encode()}, kit["bundle"],
         kit["keys"], kit["tmp"] / "c2", version=2, check=False)
    for t in range(FAST.health_cycles):
        runtime.cycle(record(float(t)))
    drop(kit["tmp"] / "c2", kit["exchange"])
    watcher.between_cycles()
    rej = events(kit["tmp"] / "outbox", "update_rejected")
    assert rej and "unknown actions ['fire_thrusters']" in rej[0]["detail"]["reason"]


def test_translator_refusing_recent_telemetry_is_rejected(kit):
    runtime, watcher = make_watcher(kit)
    for t in range(4):
        runtime.cycle(record(float(t)))
    cfg = kit["mission"].translator_config.model_dump(mode="json")
    for col in cfg["columns"]:
        if col["column"] == "RW1_SPEED":
            col["column"] = "RW_SPEED_1"  # a renamed column the telemetry does not carry
    make("translator", {"translator.json": json.dumps(cfg).encode()}, kit["bundle"],
         kit["keys"], kit["tmp"] / "t1", version=1)
    drop(kit["tmp"] / "t1", kit["exchange"])
    watcher.between_cycles()
    rej = events(kit["tmp"] / "outbox", "update_rejected")
    assert rej and "refuses all 4 recent telemetry records" in rej[0]["detail"]["reason"]


def test_changes_name_what_they_swap_and_lay_over_a_base():
    from flight_bundle.updates.validation import Changes
    from schemas.bundle import AuthoritySettings, DownlinkConfig

    base = Changes(authority=AuthoritySettings(), downlink=DownlinkConfig(), limits=FAST)
    authority = AuthoritySettings(actions={"charge": "autonomous"})
    merged = Changes(authority=authority).over(base)
    assert merged.authority is authority and merged.downlink is base.downlink
    assert merged.limits is FAST
    assert sorted(merged.runtime_parts()) == ["authority", "downlink"]
    assert Changes().empty and not Changes(limits=FAST).empty
    assert Changes(limits=FAST).runtime_parts() == {}
