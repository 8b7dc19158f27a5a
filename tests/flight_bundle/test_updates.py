"""Drop-in updates in process: signing, intake of good and hostile entries, state, watcher.

Bundles here are built from small seeded numpy MLPs (no torch), with the update system's files
added through ``pipeline.signing.update_files_for_bundle`` as the bundle stage does.
"""

from __future__ import annotations

import io
import json
import os
import time
from pathlib import Path

import numpy as np
import pytest

from schemas.errors import UpdateError
from schemas.update import UpdateLimits

FAST = UpdateLimits(poll_interval_s=0.0, settle_s=0.2, incomplete_timeout_s=0.5,
                    health_cycles=3, dry_run_samples=64, hook_timeout_s=0.7, max_entries=8,
                    max_events_per_scan=4)


# -- kit (also used by test_updates_serve.py) -------------------------------------------------

def policy_files(mission, seed=0, corrupt=False, hidden_act="tanh", blowup=None):
    """``policy.npz`` and ``policy.json`` bytes of a seeded 2-layer MLP for ``mission``.

    ``corrupt=True`` gives finite weights (so it passes its hash and the finiteness check)
    whose logits overflow to inf on every input: NaN probabilities.

    ``blowup=(k, threshold)`` makes a policy that is finite unless observation component ``k``
    exceeds ``threshold`` (normalised), where the logits overflow to inf (a health-check test).
    """
    from schemas.bundle import LayerMeta, PolicyMeta

    spec, names = mission.observation_spec, mission.action_spec.names
    rng = np.random.default_rng(seed)
    hidden = 8
    w0 = rng.normal(0, 0.5, (hidden, spec.size))
    b0 = rng.normal(0, 0.1, hidden)
    w1 = rng.normal(0, 1.0, (len(names), hidden))
    b1 = np.zeros(len(names))
    if corrupt:
        w0 *= 0.01
        b0[:] = 3.0  # every hidden unit near tanh(3) = 0.995
        w1[:] = 1.7e308  # finite, but 8 of them add up past the largest float
    if blowup is not None:
        k, threshold = blowup
        hidden_act = "relu"
        w0[:] = 0.0
        w0[:2, k] = 50.0
        b0[:] = 0.0
        b0[:2] = -50.0 * threshold
        w1[:] = 0.0
        w1[0, :2] = 1e308
        w1[1, 2:] = rng.normal(0, 1.0, hidden - 2)
    meta = PolicyMeta(
        layers=(LayerMeta(weight="w0", bias="b0", activation=hidden_act),
                LayerMeta(weight="w1", bias="b1", activation="identity")),
        observation_names=spec.names, action_names=names,
    )
    buf = io.BytesIO()
    np.savez(buf, w0=w0, b0=b0, w1=w1, b1=b1)
    return buf.getvalue(), (json.dumps(meta.model_dump(mode="json")) + "\n").encode()


def build_bundle(out: Path, mission, key_dir: Path, hooks_enabled=False, limits=FAST) -> Path:
    """A bundle directory whose policy is :func:`policy_files` seed 0, trusting ``key_dir``."""
    from pipeline.signing import update_files_for_bundle
    from pipeline.training.export import bundle_files, make_manifest, write_bundle
    from schemas.bundle import DownlinkConfig, PolicyMeta, ValidationSummary

    npz, meta_json = policy_files(mission)
    meta = PolicyMeta.model_validate_json(meta_json)
    with np.load(io.BytesIO(npz)) as z:
        arrays = {k: z[k] for k in z.files}
    files = bundle_files(meta, arrays, mission.observation_spec, mission.action_spec,
                         mission.translator_config, DownlinkConfig(health_every_cycles=1000))
    files.update(update_files_for_bundle(hooks_enabled, key_dir, limits))
    manifest = make_manifest(mission.name, files, ValidationSummary(passed=True),
                             mission.observation_spec.size, meta.action_names)
    directory = out / "bundle"
    write_bundle(files, manifest, directory, None)
    return directory


def record(t: float, rate_x_deg_s: float = 0.1) -> dict:
    """One lime telemetry record in the mission's own column names and units."""
    return {
        "TIME_S": t, "ADCS_EST_ROLL": 5.0, "ADCS_EST_PITCH": -3.0, "ADCS_EST_YAW": 40.0,
        "ADCS_RATE_X": rate_x_deg_s, "ADCS_RATE_Y": -0.05, "ADCS_RATE_Z": 0.02,
        "GPS_POS_X": 6878.0 * np.cos(t / 900), "GPS_POS_Y": 6878.0 * np.sin(t / 900),
        "GPS_POS_Z": 0.0, "GPS_VEL_X": -7.6 * np.sin(t / 900), "GPS_VEL_Y": 7.6 * np.cos(t / 900),
        "GPS_VEL_Z": 0.0, "RW1_SPEED": 1200.0, "RW2_SPEED": -800.0, "RW3_SPEED": 300.0,
        "EPS_BATT_V": 7.5, "EPS_BATT_I": 600.0, "EPS_BATT_DIR": 1.0,
        "CSS_SUN_X": 0.0, "CSS_SUN_Y": 0.0, "CSS_SUN_Z": -1.0,
    }


def make(kind, files: dict[str, bytes], bundle: Path, key: Path, out: Path, version: int):
    """Write ``files`` to a scratch dir and build the signed update ``out``."""
    from schemas.update import KIND_FILES

    scratch = out.with_name(out.name + ".src")
    scratch.mkdir(parents=True, exist_ok=True)
    paths = []
    for name in KIND_FILES[kind]:
        (scratch / name).write_bytes(files[name])
        paths.append(scratch / name)
    from pipeline.signing import make_update

    return make_update(kind, paths, bundle=bundle, key=key, out_dir=out, version=version)


def drop(update: Path, exchange: Path, name: str | None = None) -> Path:
    """Copy an update directory into the exchange directory (files first, manifest last)."""
    dest = exchange / (name or update.name)
    dest.mkdir(parents=True)
    for p in sorted(update.iterdir(), key=lambda p: p.name == "update.json"):
        (dest / p.name).write_bytes(p.read_bytes())
    return dest


@pytest.fixture
def kit(tmp_path, lime):
    from pipeline.signing import keygen

    keys = tmp_path / "keys"
    keygen(keys)
    bundle = build_bundle(tmp_path, lime, keys)
    exchange = tmp_path / "exchange"
    exchange.mkdir()
    return {"tmp": tmp_path, "keys": keys, "bundle": bundle, "exchange": exchange,
            "mission": lime}


class Clock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def make_watcher(kit, clock=None, hooks=False):
    from flight_bundle.bundle import load_bundle
    from flight_bundle.runtime import Runtime
    from flight_bundle.sink import JsonLinesSink
    from flight_bundle.updates.watcher import UpdateWatcher

    bundle = kit["bundle"]
    if hooks:
        bundle = build_bundle(kit["tmp"] / "hooked", kit["mission"], kit["keys"],
                              hooks_enabled=True)
        kit["bundle"] = bundle
    runtime = Runtime(load_bundle(bundle), JsonLinesSink(kit["tmp"] / "outbox"))
    watcher = UpdateWatcher(runtime, kit["exchange"], clock=clock or Clock())
    watcher.restore()
    return runtime, watcher


def events(outbox: Path, kind: str | None = None) -> list[dict]:
    path = outbox / "events.jsonl"
    if not path.exists():
        return []
    out = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    return [e for e in out if kind is None or e["kind"] == kind]


# -- signing ----------------------------------------------------------------------------------

def test_signed_update_verifies_and_a_changed_byte_does_not(kit):
    from flight_bundle.updates.signature import load_public_key, verify_manifest
    from schemas.update import UpdateManifest

    npz, meta = policy_files(kit["mission"], seed=1)
    m = make("policy", {"policy.npz": npz, "policy.json": meta}, kit["bundle"], kit["keys"],
             kit["tmp"] / "u1", version=5)
    key = load_public_key(kit["bundle"])
    verify_manifest(m, key, "u1")
    forged = UpdateManifest.model_validate({**m.model_dump(mode="json"), "version": 6})
    with pytest.raises(UpdateError, match="does not verify"):
        verify_manifest(forged, key, "u1")


def test_update_make_refuses_a_key_the_bundle_does_not_trust(kit):
    from pipeline.signing import keygen

    other = kit["tmp"] / "other"
    keygen(other)
    npz, meta = policy_files(kit["mission"])
    with pytest.raises(UpdateError, match="is not the one bundle"):
        make("policy", {"policy.npz": npz, "policy.json": meta}, kit["bundle"], other,
             kit["tmp"] / "u", version=1)


def test_manifest_refuses_path_traversal_names():
    from schemas.update import UpdateFile

    with pytest.raises(ValueError, match="not a plain name"):
        UpdateFile(name="../../etc/passwd", size=1, sha256="0" * 64)


# -- intake -----------------------------------------------------------------------------------

def test_half_copied_update_is_waited_for_then_accepted(kit):
    runtime, watcher = make_watcher(kit)
    npz, meta = policy_files(kit["mission"], seed=2)
    make("policy", {"policy.npz": npz, "policy.json": meta}, kit["bundle"], kit["keys"],
         kit["tmp"] / "p2", version=2)
    dest = kit["exchange"] / "p2"
    dest.mkdir()
    (dest / "update.json").write_bytes((kit["tmp"] / "p2" / "update.json").read_bytes())
    (dest / "policy.json").write_bytes(meta)
    (dest / "policy.npz").write_bytes(npz[: len(npz) // 2])  # half copied
    watcher.between_cycles()
    assert dest.exists() and not events(kit["tmp"] / "outbox", "update_accepted")
    with (dest / "policy.npz").open("ab") as fh:
        fh.write(npz[len(npz) // 2:])
    watcher.between_cycles()
    acc = events(kit["tmp"] / "outbox", "update_accepted")
    assert [e["detail"]["version"] for e in acc] == [2]
    assert runtime.parts.version.endswith("policy-2")
    assert not dest.exists() and len(list((kit["exchange"] / "archive").iterdir())) == 2


@pytest.mark.parametrize("case", ["symlink_entry", "symlink_child", "hardlink", "oversize",
                                  "plain_file", "other_mission", "forged", "hooks_off",
                                  "unlisted"])
def test_hostile_entries_are_rejected_with_their_reason(kit, case):
    runtime, watcher = make_watcher(kit)
    ex, tmp = kit["exchange"], kit["tmp"]
    npz, meta = policy_files(kit["mission"], seed=3)
    good = tmp / "good"
    make("policy", {"policy.npz": npz, "policy.json": meta}, kit["bundle"], kit["keys"], good,
         version=3)
    expect = {
        "symlink_entry": "symbolic link", "symlink_child": "symbolic link",
        "hardlink": "hard link", "oversize": "larger than", "plain_file": "plain file",
        "other_mission": "mission", "forged": "does not verify", "hooks_off": "hooks are disabled",
        "unlisted": "not listed",
    }[case]
    if case == "symlink_entry":
        os.symlink("/etc", ex / "evil")
    elif case == "symlink_child":
        d = drop(good, ex)
        (d / "policy.npz").unlink()
        os.symlink("/etc/passwd", d / "policy.npz")
    elif case == "hardlink":
        d = drop(good, ex)
        outside = tmp / "outside.bin"
        outside.write_bytes(npz)
        (d / "policy.npz").unlink()
        os.link(outside, d / "policy.npz")
    elif case == "oversize":
        d = ex / "big"
        d.mkdir()
        with (d / "policy.npz").open("wb") as fh:
            fh.truncate(FAST.max_file_bytes + 1)
    elif case == "plain_file":
        (ex / "policy.npz").write_bytes(npz)
    elif case == "other_mission":
        d = drop(good, ex)
        data = json.loads((d / "update.json").read_text())
        data["mission"] = "sixu"
        (d / "update.json").write_text(json.dumps(data))
    elif case == "forged":
        d = drop(good, ex)
        data = json.loads((d / "update.json").read_text())
        data["version"] = 99
        (d / "update.json").write_text(json.dumps(data))
    elif case == "hooks_off":
        make("hook", {"hook.py": b"print('hi')\n"}, kit["bundle"], kit["keys"], tmp / "h",
             version=1)
        drop(tmp / "h", ex)
    elif case == "unlisted":
        d = drop(good, ex)
        (d / "extra.bin").write_bytes(b"x")
        watcher.between_cycles()
        time.sleep(FAST.settle_s + 0.05)
        watcher.intake.clock = time.monotonic
    watcher.intake.clock = time.monotonic
    watcher.between_cycles()
    if case == "unlisted":
        time.sleep(FAST.settle_s + 0.05)
        watcher.between_cycles()
    rej = events(tmp / "outbox", "update_rejected")
    assert len(rej) == 1, rej
    assert expect in rej[0]["detail"]["reason"]
    assert rej[0]["detail"]["moved_to"].startswith("rejected/")
    assert [p.name for p in ex.iterdir() if p.name not in {"archive", "rejected", ".state"}] == []
    assert runtime.parts.version == runtime.bundle.manifest.bundle_version  # nothing swapped
    if case == "symlink_child":
        assert Path("/etc/passwd").exists()  # the link was moved, not its target


def test_replayed_version_is_rejected_after_acceptance(kit):
    runtime, watcher = make_watcher(kit)
    npz, meta = policy_files(kit["mission"], seed=4)
    make("policy", {"policy.npz": npz, "policy.json": meta}, kit["bundle"], kit["keys"],
         kit["tmp"] / "p4", version=4)
    drop(kit["tmp"] / "p4", kit["exchange"])
    watcher.between_cycles()
    drop(kit["tmp"] / "p4", kit["exchange"], name="p4-again")
    watcher.between_cycles()
    rej = events(kit["tmp"] / "outbox", "update_rejected")
    assert len(rej) == 1 and "not above the last policy version 4" in rej[0]["detail"]["reason"]


def test_flood_is_refused_beyond_the_entry_limit(kit):
    runtime, watcher = make_watcher(kit)
    for i in range(FAST.max_entries + 12):
        (kit["exchange"] / f"junk{i:03d}").write_bytes(b"x")
    watcher.between_cycles()
    rej = events(kit["tmp"] / "outbox", "update_rejected")
    flood = events(kit["tmp"] / "outbox", "update_flood")
    assert len(rej) == FAST.max_events_per_scan
    assert flood and flood[0]["detail"]["count"] == FAST.max_entries + 12 - FAST.max_events_per_scan
    assert len(list((kit["exchange"] / "rejected").glob("*.reason"))) == FAST.max_entries + 12


# -- validation, trial, rollback ----------------------------------------------------------------

def test_policy_passing_its_hash_but_failing_the_dry_run_is_rejected(kit):
    runtime, watcher = make_watcher(kit)
    for t in range(5):
        runtime.cycle(record(10.0 * t))
    npz, meta = policy_files(kit["mission"], seed=5, corrupt=True)
    make("policy", {"policy.npz": npz, "policy.json": meta}, kit["bundle"], kit["keys"],
         kit["tmp"] / "p5", version=5)
    drop(kit["tmp"] / "p5", kit["exchange"])
    watcher.between_cycles()
    rej = events(kit["tmp"] / "outbox", "update_rejected")
    assert len(rej) == 1 and "non-finite action probabilities" in rej[0]["detail"]["reason"]
    assert runtime.parts.version == runtime.bundle.manifest.bundle_version
    assert watcher.state.last_version("policy") == 5  # consumed: never tried again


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


def test_state_falls_back_to_previous_commit_when_damaged(tmp_path):
    from flight_bundle.updates.store import StateFile, StateStore

    store = StateStore(tmp_path)
    s = StateFile()
    s.note("policy", 3, "p3", "accepted")
    store.commit(s)
    s.note("policy", 4, "p4", "accepted")
    store.commit(s)
    (tmp_path / "state.json").write_text('{"format": 1, "act')  # torn write
    again = StateStore(tmp_path).load()
    assert again.last_version("policy") == 3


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
         kit["keys"], kit["tmp"] / "c2", version=2)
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


def test_hook_runs_in_a_child_with_a_time_limit_and_its_output_is_downlinked(kit):
    runtime, watcher = make_watcher(kit, hooks=True)
    make("hook", {"hook.py": b"import os\nprint('hello from', os.environ['HOOK_MISSION'])\n"},
         kit["bundle"], kit["keys"], kit["tmp"] / "h1", version=1)
    drop(kit["tmp"] / "h1", kit["exchange"])
    watcher.between_cycles()
    make("hook", {"hook.py": b"import time\nprint('stuck', flush=True)\ntime.sleep(60)\n"},
         kit["bundle"], kit["keys"], kit["tmp"] / "h2", version=2)
    deadline = time.monotonic() + 5
    while not events(kit["tmp"] / "outbox", "hook_result") and time.monotonic() < deadline:
        time.sleep(0.02)
        watcher.between_cycles()
    first = events(kit["tmp"] / "outbox", "hook_result")[0]["detail"]
    assert first["status"] == "ok" and first["stdout"].strip() == "hello from lime"
    drop(kit["tmp"] / "h2", kit["exchange"])
    start = time.monotonic()
    while len(events(kit["tmp"] / "outbox", "hook_result")) < 2 and time.monotonic() - start < 8:
        time.sleep(0.05)
        watcher.between_cycles()
    second = events(kit["tmp"] / "outbox", "hook_result")[1]["detail"]
    assert second["status"] == "timed_out" and "stuck" in second["stdout"]
    assert FAST.hook_timeout_s <= time.monotonic() - start < FAST.hook_timeout_s + 3


def test_inotify_skips_idle_scans_but_not_a_drop(kit):
    from flight_bundle.updates.dirwatch import make_notifier

    if make_notifier(kit["exchange"]) is None:
        pytest.skip("no inotify on this platform")
    clock = Clock()
    runtime, watcher = make_watcher(kit, clock=clock)
    assert watcher.notifier is not None
    scans = []
    real = watcher.intake.scan
    watcher.intake.scan = lambda stage=True: scans.append(clock.t) or real(stage)
    for _ in range(5):  # empty and idle: one scan, then nothing until the fallback is due
        clock.t += 1.0
        watcher.between_cycles()
    assert len(scans) == 1
    npz, meta = policy_files(kit["mission"], seed=4)
    make("policy", {"policy.npz": npz, "policy.json": meta}, kit["bundle"], kit["keys"],
         kit["tmp"] / "p4", version=4)
    drop(kit["tmp"] / "p4", kit["exchange"])
    clock.t += 1.0
    watcher.between_cycles()  # the drop is seen at once, not at the next full scan
    assert len(scans) == 2
    assert [e["detail"]["version"] for e in events(kit["tmp"] / "outbox", "update_accepted")] == [4]
    clock.t += watcher.limits.full_scan_interval_s + 1
    watcher.between_cycles()  # the fallback full scan (a network mount sends no events)
    assert len(scans) == 3


def test_without_event_watch_every_poll_scans(kit):
    clock = Clock()
    runtime, watcher = make_watcher(kit, clock=clock)
    watcher.notifier = None  # as on a platform without inotify, or limits.event_watch false
    scans = []
    real = watcher.intake.scan
    watcher.intake.scan = lambda stage=True: scans.append(clock.t) or real(stage)
    for _ in range(3):
        clock.t += 1.0
        watcher.between_cycles()
    assert len(scans) == 3
