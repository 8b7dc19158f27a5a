"""The bundle stage: the validated policy -> a flight bundle directory and a single-file archive.

Reads the best policy of the train stage and the gate of the validate stage. A policy whose gate
failed is refused unless ``pipeline run --force``; the manifest then says ``forced: true``. The
stage writes ``bundle/`` and ``<mission>-bundle.tar.zst``, loads both back with the onboard
loader (hash verification included) and checks numpy-vs-torch parity on sampled observations.
The update system's files (the ground's public key, the watcher settings) come from
:func:`pipeline.signing.update_files_for_bundle` and are hashed with the rest. The downlink's
prefix codes (``downlink.codes.json``) are trained on a twin rollout of ``downlink.train_time``
flown by this bundle (:mod:`pipeline.downlink.training`) unless the mission's downlink turns them
off (``prefix_codes: false``).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.downlink.training import train_for_bundle
from pipeline.stages.base import StageContext
from pipeline.training.export import (
    bundle_files,
    check_translator,
    export_policy,
    make_manifest,
    write_bundle,
)
from schemas.bundle import DownlinkConfig, ValidationSummary
from schemas.errors import StageError
from schemas.packet import CODES_FILE, PacketConfig

BUNDLE_DIR = "bundle"
PARITY_SEED = 20240601
#: Parity observations are drawn uniformly from +-this (inputs are SI / scale, mostly within 1).
PARITY_RANGE = 1.5


def archive_name(mission_name: str) -> str:
    return f"{mission_name}-bundle.tar.zst"


def parity(trained: Any, numpy_policy: Any, n: int, size: int, seed: int = PARITY_SEED) -> float:
    """Largest |p_numpy - p_torch| over ``n`` uniformly sampled observations (a recurrent
    policy: also along sequences of them, its state carried)."""
    rng = np.random.default_rng(seed)
    obs = rng.uniform(-PARITY_RANGE, PARITY_RANGE, size=(n, size)).astype(np.float32)
    worst = float(np.max(np.abs(numpy_policy.probs(obs) - trained.probs(obs))))
    if getattr(numpy_policy, "recurrent", None) is not None:  # and along sequences of them
        from pipeline.training.recurrent import sequence_parity

        seq = sequence_parity(trained.probs, numpy_policy, obs, 0.0, trained.obs_spec.names)
        worst = max(worst, seq["max_abs_difference"])
    return worst


def validation_summary(validate_dir: Path | None, force: bool) -> ValidationSummary:
    """The validate stage's verdict; refuses a failing (or missing) gate unless forced.

    Raises:
        StageError: the gate failed or no report exists, and ``force`` is off.
    """
    if validate_dir is None:
        if not force:
            raise StageError(
                "bundle: no validate stage output; a policy is bundled only after validation "
                "(hint: run the validate stage, or pass --force to bundle it unvalidated)"
            )
        return ValidationSummary(passed=None, reasons=("no validation report",), forced=True)
    from pipeline.validation.report import REPORT_JSON, read_gate

    gate = read_gate(validate_dir)
    report_path = Path(validate_dir) / REPORT_JSON
    digest = hashlib.sha256(report_path.read_bytes()).hexdigest()
    report = json.loads(report_path.read_text(encoding="utf-8"))
    passed = bool(gate["passed"])
    reasons = tuple(str(r) for r in gate.get("reasons", ()))
    if not passed and not force:
        raise StageError(
            "bundle: the validate gate failed, so the policy is not bundled: "
            + "; ".join(reasons)
            + " (hint: fix the policy, or pass --force to bundle it anyway; the manifest will "
            "say forced: true)"
        )
    details = {
        f"check:{name}": bool(ok) for name, ok in sorted(gate.get("checks", {}).items())
    }
    for key in ("policy", "mission"):
        if isinstance(report.get(key), str):
            details[key] = report[key]
    return ValidationSummary(
        passed=passed, reasons=reasons, forced=not passed, report_sha256=digest, details=details
    )


def _update_key_digest() -> str:
    """sha256 of the ground public key the bundle will embed.

    Part of the stage's key, so a new ground key rebuilds the bundle rather than reusing one
    that ships the old public key. On a fresh clone the key pair is made here, before the first
    key is computed, so the run that makes it and the next one agree on the key.
    """
    from pipeline.signing import operator_keys, public_key_for_bundle

    operators = sorted((n, k.public_key) for n, k in operator_keys().items())  # approval keys
    return hashlib.sha256((public_key_for_bundle() + (repr(operators) if operators else ""))
                          .encode()).hexdigest()


class BundleStage:
    """Stage ``bundle``: needs ``train`` and ``validate``; see the module docstring."""

    name = "bundle"
    needs = ("train", "validate")

    def config_key(self, mission) -> Any:
        return {
            "bundle": mission.bundle.model_dump(mode="json"),
            "downlink": mission.downlink.model_dump(mode="json"),
            "epoch": mission.orbit.epoch_utc.isoformat(),  # the downlink layout carries it
            "observation": mission.observation_spec.model_dump(mode="json"),
            "actions": mission.action_spec.model_dump(mode="json"),
            "translator": mission.translator_config.model_dump(mode="json"),
            "name": mission.name,
            "update_key": _update_key_digest(),
        }

    def run(self, ctx: StageContext) -> dict[str, Any]:
        from flight_bundle.bundle import load_bundle
        from pipeline.downlink.decode import packet_config_for
        from pipeline.training.trained import load_trained

        mission = ctx.mission
        settings = mission.bundle
        if "train" not in ctx.inputs:
            raise StageError("bundle: no train stage output to bundle")
        summary = validation_summary(ctx.inputs.get("validate"), ctx.force)
        from pipeline.stages.validate import chosen_policy_dir

        trained = load_trained(chosen_policy_dir(ctx.inputs["train"], ctx.inputs.get("validate")))
        obs_spec = mission.observation_spec
        if trained.obs_spec.names != obs_spec.names:
            raise StageError(
                f"bundle: the trained policy's observation {list(trained.obs_spec.names)} is "
                f"not the mission's {list(obs_spec.names)}; retrain"
            )
        ctx.progress.log(f"bundle: exporting {trained.path}")
        meta, arrays = export_policy(trained, obs_spec, trained.action_names)
        downlink = DownlinkConfig(
            health_every_cycles=settings.health_every_cycles,
            max_packet_bytes=mission.downlink.max_packet_bytes,
            byte_budget_per_pass=mission.downlink.byte_budget_per_pass,
            # unit-free PacketConfig (SI steps): the encoder onboard reads it without unyt
            settings=packet_config_for(mission).model_dump(mode="json"),
        )
        translator = mission.translator_config
        check_translator(translator, obs_spec)
        files = bundle_files(meta, arrays, obs_spec, mission.action_spec, translator, downlink)
        # The update watcher's files: the ground's public key and the watcher settings.
        from pipeline.signing import update_files_for_bundle

        files.update(update_files_for_bundle(hooks_enabled=settings.hooks_enabled))
        manifest = make_manifest(mission.name, files, summary, obs_spec.size, meta.action_names)
        directory = ctx.out_dir / BUNDLE_DIR
        archive = ctx.out_dir / archive_name(mission.name) if settings.archive else None
        codes, bodies = {}, 0
        if PacketConfig.model_validate(downlink.settings).prefix_codes:
            # the downlink's prefix codes, trained on what this very bundle would send
            write_bundle(files, manifest, directory, None)
            days = mission.downlink.train_time / 86400.0
            bodies, codes = train_for_bundle(load_bundle(directory), mission, days=days)
            if codes:
                files[CODES_FILE] = json.dumps(codes, sort_keys=True, separators=(",", ":")).encode()
            manifest = make_manifest(mission.name, files, summary, obs_spec.size, meta.action_names)
            ctx.progress.log(f"bundle: downlink prefix codes for {len(codes)} columns, trained on "
                             f"{bodies} packet bodies of a {days:g} d twin rollout")
        write_bundle(files, manifest, directory, archive)
        bundle = load_bundle(directory)  # the onboard loader, hashes and all
        if archive is not None:
            load_bundle(archive)
        worst = parity(trained, bundle.policy, settings.parity_samples, obs_spec.size)
        if worst > settings.parity_tolerance:
            raise StageError(
                f"bundle: parity: the numpy policy differs from the torch policy by {worst:.3g} "
                f"in some action probability over {settings.parity_samples} observations "
                f"(allowed {settings.parity_tolerance:g})"
            )
        ctx.progress.log(
            f"bundle: {manifest.bundle_version} written; parity {worst:.2g} over "
            f"{settings.parity_samples} observations"
            + ("; FORCED past a failing gate" if summary.forced else "")
        )
        artifacts = {"bundle": BUNDLE_DIR}
        if archive is not None:
            artifacts["archive"] = archive.name
        metrics = {"parity_max_abs": worst, "files": len(manifest.files),
                   "downlink_coded_columns": len(codes), "downlink_training_bodies": bodies}
        if archive is not None:
            metrics["archive_bytes"] = archive.stat().st_size
        return {
            "artifacts": artifacts,
            "metrics": metrics,
            "bundle_version": manifest.bundle_version,
            "forced": summary.forced,
            "validation_passed": summary.passed,
        }
