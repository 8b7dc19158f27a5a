"""The bundle stage: gate obeyed, --force recorded, directory + archive verified, parity."""

from __future__ import annotations

import json

import pytest

from flight_bundle import load_bundle
from pipeline.progress import NullProgress
from pipeline.stages.base import StageContext
from pipeline.stages.bundle import BundleStage, archive_name
from schemas.errors import StageError


@pytest.fixture(scope="module")
def train_dir(tmp_path_factory, lime):
    """A train stage output: best/policy.zip (an untrained SB3 PPO on the twin) + meta.json."""
    from stable_baselines3 import PPO

    from pipeline.training.trained import META_FORMAT
    from twin import make_env

    root = tmp_path_factory.mktemp("train")
    (root / "best").mkdir()
    env = make_env(lime, seed=0, duration_s=3600.0)
    model = PPO("MlpPolicy", env, n_steps=64, batch_size=64, seed=0, device="cpu")
    model.save(root / "best" / "policy.zip")
    meta = {
        "format": META_FORMAT,
        "observation_spec": lime.observation_spec.model_dump(mode="json"),
        "action_names": list(lime.action_spec.names),
    }
    (root / "best" / "meta.json").write_text(json.dumps(meta))
    return root


def validate_dir(tmp_path, passed: bool):
    from pipeline.validation.report import REPORT_FORMAT

    d = tmp_path / "validate"
    d.mkdir(parents=True)
    gate = {"passed": passed, "reasons": [] if passed else ["sanity case x: failed"],
            "checks": {"sanity:x": passed}}
    (d / "report.json").write_text(json.dumps({"format": REPORT_FORMAT, "mission": "lime",
                                               "gate": gate}))
    return d


@pytest.fixture(autouse=True)
def key_dir(tmp_path, monkeypatch):
    """The stage makes (or reads) the ground signing key here, never in the repo."""
    monkeypatch.setenv("CUBESAT_UPDATE_KEY_DIR", str(tmp_path / "keys"))
    return tmp_path / "keys"


def run(tmp_path, lime, train_dir, passed: bool, force: bool):
    out = tmp_path / "out"
    out.mkdir(parents=True)
    week = lime.downlink.model_copy(update={"train_time": 7 * 86400.0})  # the tables in ~3 s, not ~20
    ctx = StageContext(mission=lime.model_copy(update={"downlink": week}), out_dir=out,
                       inputs={"train": train_dir, "validate": validate_dir(tmp_path, passed)},
                       force=force, progress=NullProgress())
    return out, BundleStage().run(ctx)


@pytest.mark.slow
def test_bundles_a_validated_policy(tmp_path, lime, train_dir):
    out, summary = run(tmp_path, lime, train_dir, passed=True, force=False)
    assert summary["forced"] is False and summary["metrics"]["parity_max_abs"] < 1e-5
    for path in (out / "bundle", out / archive_name("lime")):
        b = load_bundle(path)
        assert b.manifest.validation.passed is True and b.manifest.forced is False
        assert b.manifest.validation.report_sha256 is not None
        assert b.manifest.packages["stable-baselines3"]
    assert summary["artifacts"] == {"bundle": "bundle", "archive": "lime-bundle.tar.zst"}
    assert {"update_key.json", "updates.json"} <= set(b.manifest.files)  # hashed with the rest
    # the downlink's prefix codes, trained on the twin, are hashed with the rest and used onboard
    from flight_bundle.downlink import sink_for_bundle
    from schemas.packet import CODES_FILE

    assert CODES_FILE in b.manifest.files
    assert summary["metrics"]["downlink_coded_columns"] == len(json.loads(b.files[CODES_FILE])) > 0
    # trained on the mission's downlink.train_time (a week here): 4 windows a day, 3 tiers each,
    # and at most one more window: the chained episodes' record times can reach past the week's
    # last boundary (the twin of this policy gives 85 bodies; why one tier spills is not pinned)
    assert 7 * 4 * 3 <= summary["metrics"]["downlink_training_bodies"] <= (7 * 4 + 1) * 3
    sink = sink_for_bundle(b, out / "outbox", fsync=False)
    assert any(f.code for s in sink.layout.streams for f in s.fields)


@pytest.mark.slow
def test_refuses_a_failing_gate_unless_forced(tmp_path, lime, train_dir):
    with pytest.raises(StageError, match="validate gate failed.*sanity case x: failed.*--force"):
        run(tmp_path / "a", lime, train_dir, passed=False, force=False)
    out, summary = run(tmp_path / "b", lime, train_dir, passed=False, force=True)
    manifest = json.loads((out / "bundle" / "manifest.json").read_text())
    assert manifest["forced"] is True and summary["forced"] is True
    assert manifest["validation"]["reasons"] == ["sanity case x: failed"]


def test_config_key_follows_the_bundle_inputs(lime):
    from schemas.loader import load_mission

    stage = BundleStage()
    other = load_mission("missions/lime.yaml", ["actions.1.authority=autonomous"])
    assert stage.config_key(lime) != stage.config_key(other)
    assert stage.needs == ("train", "validate")


def test_config_key_follows_the_ground_signing_key(lime, key_dir):
    from pipeline.signing import keygen

    stage = BundleStage()
    first = stage.config_key(lime)  # a fresh key dir: the key pair is made for it
    assert (key_dir / "update_key.secret").exists()
    assert stage.config_key(lime) == first  # so the next run's key is the same
    keygen(key_dir, overwrite=True)
    assert stage.config_key(lime) != first
