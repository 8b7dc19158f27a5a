"""Export a trained policy into a flight bundle: plain arrays, JSON specs, a hashed manifest.

:func:`export_policy` turns a trained policy (an actor's logits, DQN's Q values, or the rule)
into arrays and a :class:`~schemas.bundle.PolicyMeta` with its action masks;
:func:`bundle_files` assembles every file of a bundle from the mission and the policy;
:func:`write_bundle` writes the directory, its manifest (with the sha256 of every file) and a
single-file ``.tar.zst`` archive of it.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import io
import json
import platform
import tarfile
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from schemas import bundle as layout
from schemas.bundle import (
    AuthoritySettings,
    BundleManifest,
    DownlinkConfig,
    LayerMeta,
    PolicyMeta,
    ValidationSummary,
)
from schemas.errors import StageError
from schemas.specs import ActionSpec, ObservationSpec
from schemas.telemetry import TranslatorConfig

#: Packages whose versions the manifest records.
RECORDED_PACKAGES = (
    "cubesat-rl-pipeline", "numpy", "pydantic", "zstandard", "pynacl", "spacepackets",
    "torch", "stable-baselines3", "gymnasium", "unyt",
)


def _dense(modules, head, what: str) -> tuple[list[Any], list[str]]:
    """Linear layers and their activations of an SB3 MLP, then its head."""
    import torch.nn as nn

    linears: list[nn.Linear] = []
    activations: list[str] = []
    for module in modules:
        if isinstance(module, nn.Linear):
            linears.append(module)
            activations.append("identity")
        elif isinstance(module, nn.Tanh | nn.ReLU):
            if not linears or activations[-1] != "identity":
                raise StageError("bundle: export: an activation without a preceding Linear layer")
            activations[-1] = "tanh" if isinstance(module, nn.Tanh) else "relu"
        else:
            raise StageError(
                f"bundle: export: layer {type(module).__name__} in the {what} is not supported "
                "by the numpy runtime (Linear, Tanh, ReLU only)"
            )
    if head is not None:
        linears.append(head)
        activations.append("identity")
    if not linears or activations[-1] != "identity":
        raise StageError(f"bundle: export: the {what} does not end in a Linear layer")
    return linears, activations


def _flatten_only(extractor: Any) -> None:
    if type(extractor).__name__ != "FlattenExtractor":
        raise StageError(
            f"bundle: export: feature extractor {type(extractor).__name__} is not a plain "
            "flatten; the numpy runtime runs MLP policies only"
        )


def export_policy(model: Any, obs_spec: ObservationSpec, action_names: tuple[str, ...]):
    """A policy as arrays and a :class:`~schemas.bundle.PolicyMeta`.

    Args:
        model: A :class:`~pipeline.training.trained.TrainedPolicy` (any algorithm, its masks
            and DQN temperature from its meta), or an SB3 actor-critic model (PPO, A2C,
            MaskablePPO) or its ``policy`` (no masks).
        obs_spec: Observation spec the network consumes (already-normalised inputs).
        action_names: Action ``i`` is ``action_names[i]``.

    Returns:
        ``(PolicyMeta, {array name: float32 array})``.

    Raises:
        StageError: a layer the numpy runtime cannot run (anything but Linear/Tanh/ReLU), or a
            feature extractor that is not a plain flatten.
    """
    from pipeline.training.trained import TrainedPolicy

    common: dict[str, Any] = {
        "observation_names": obs_spec.names, "action_names": tuple(action_names),
    }
    if isinstance(model, TrainedPolicy):
        common["masks"] = model.masks
        common["algorithm"] = model.algorithm
        if model.model is None:
            arrays = model.rule_arrays  # float64: the rule compares against thresholds
            return PolicyMeta(kind="rule", rule=model.rule, **common), arrays
        if model.algorithm == "recurrent_ppo":
            from pipeline.training.recurrent import export_recurrent

            recurrent, head, arrays = export_recurrent(model.model, obs_spec, tuple(action_names),
                                                       model.steady_steps)
            return PolicyMeta(kind="recurrent", layers=head, recurrent=recurrent,
                              **common), arrays
        if model.algorithm == "dqn":
            q = model.model.policy.q_net
            _flatten_only(q.features_extractor)
            linears, activations = _dense(q.q_net, None, "Q network")
            return _layers(linears, activations, obs_spec,
                           kind="q_values", temperature=model.temperature, **common)
        model = model.model
    policy = getattr(model, "policy", model)
    if hasattr(policy, "lstm_actor"):
        raise StageError("bundle: export: a recurrent policy exports from its TrainedPolicy "
                         "(pipeline.training.trained.load_trained), which knows its steady_steps")
    _flatten_only(getattr(policy, "pi_features_extractor", policy.features_extractor))
    linears, activations = _dense(policy.mlp_extractor.policy_net, policy.action_net, "actor")
    return _layers(linears, activations, obs_spec, kind="actor", **common)


def _layers(linears, activations, obs_spec, **meta_fields):
    action_names = meta_fields["action_names"]
    arrays: dict[str, np.ndarray] = {}
    layers = []
    for i, (lin, act) in enumerate(zip(linears, activations, strict=True)):
        arrays[f"W{i}"] = lin.weight.detach().cpu().numpy().astype(np.float32).copy()
        arrays[f"b{i}"] = lin.bias.detach().cpu().numpy().astype(np.float32).copy()
        layers.append(LayerMeta(weight=f"W{i}", bias=f"b{i}", activation=act))
    n_in = arrays["W0"].shape[1]
    if n_in != obs_spec.size or arrays[f"W{len(layers) - 1}"].shape[0] != len(action_names):
        raise StageError(
            f"bundle: export: the network maps {n_in} inputs to "
            f"{arrays[f'W{len(layers) - 1}'].shape[0]} actions, the specs say {obs_spec.size} "
            f"inputs and {len(action_names)} actions"
        )
    return PolicyMeta(layers=tuple(layers), **meta_fields), arrays


def check_translator(translator: TranslatorConfig, obs_spec: ObservationSpec) -> None:
    """Check every column's SI factor with unyt, and that the onboard translator can run it.

    For each column the factor is recomputed from the column's unit and the dimension of the
    signal it feeds (not the dimension the column claims), so a column whose unit does not
    measure its signal, or whose factor was altered, is caught before it flies. Each shipped
    unit spelling must be one :func:`~schemas.quantity.unit_spellings` derives, or a unit unyt
    reads, with the factor unyt gives to the column's unit.

    Raises:
        StageError: listing every column that fails, or a feature the translator cannot derive.
    """
    from flight_bundle.translator import Translator
    from schemas.errors import PipelineError
    from schemas.quantity import unit_factor, unit_spellings
    from schemas.telemetry import signal_dimension

    problems = []
    for col in translator.columns:
        dimension = col.quantity or signal_dimension(col.signal.split("[")[0])
        try:
            factor = unit_factor(col.unit, dimension)
        except PipelineError as exc:
            problems.append(f"column {col.column!r} ({col.signal}): {exc}")
            continue
        if not np.isclose(factor, col.si_factor, rtol=1e-12, atol=0.0):
            problems.append(
                f"column {col.column!r} ({col.signal}): si_factor {col.si_factor!r} but unyt "
                f"converts 1 {col.unit or 'dimensionless'} to {factor!r} SI"
            )
        derived = unit_spellings(col.unit, dimension) if col.unit_spellings else {}
        for spelling, given in col.unit_spellings.items():
            try:
                expected = (derived[spelling] if spelling in derived
                            else unit_factor(spelling, dimension) / factor)
            except PipelineError as exc:
                problems.append(f"column {col.column!r}: unit spelling {spelling!r}: {exc}")
                continue
            if not np.isclose(given, expected, rtol=1e-12, atol=0.0):
                problems.append(
                    f"column {col.column!r}: unit spelling {spelling!r} ships factor {given!r} "
                    f"to {col.unit or 'dimensionless'!r}, unyt gives {expected!r}"
                )
    if problems:
        raise StageError("bundle: translator: " + "; ".join(problems))
    try:
        Translator(translator, obs_spec)
    except PipelineError as exc:
        raise StageError(f"bundle: translator: {exc}") from exc


def _json(model_or_obj: Any) -> bytes:
    data = model_or_obj.model_dump(mode="json") if hasattr(model_or_obj, "model_dump") else model_or_obj
    return (json.dumps(data, indent=2, sort_keys=True) + "\n").encode()


def _npz(arrays: dict[str, np.ndarray]) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def bundle_files(
    meta: PolicyMeta,
    arrays: dict[str, np.ndarray],
    obs_spec: ObservationSpec,
    action_spec: ActionSpec,
    translator: TranslatorConfig,
    downlink: DownlinkConfig,
    authority: AuthoritySettings | None = None,
) -> dict[str, bytes]:
    """Every file of a bundle but the manifest, by relative path.

    ``authority.json`` is taken from the action spec (each action's declared authority; the
    default is ``recommend``) unless given; ``instructions.json`` lists each action's operator
    instructions.
    """
    if authority is None:
        authority = AuthoritySettings(
            default="recommend", actions={a.name: a.authority for a in action_spec.actions}
        )
    instructions = {a.name: list(a.instructions) for a in action_spec.actions}
    return {
        layout.POLICY_ARRAYS: _npz(arrays),
        layout.POLICY_META: _json(meta),
        layout.OBSERVATION_SPEC: _json(obs_spec),
        layout.ACTION_SPEC: _json(action_spec),
        layout.TRANSLATOR: _json(translator),
        layout.INSTRUCTIONS: _json(instructions),
        layout.AUTHORITY: _json(authority),
        layout.DOWNLINK: _json(downlink),
    }


def package_versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for name in RECORDED_PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            continue
    return out


def make_manifest(
    mission: str,
    files: dict[str, bytes],
    validation: ValidationSummary,
    obs_size: int,
    action_names: tuple[str, ...],
    note: str = "",
    created_utc: str | None = None,
) -> BundleManifest:
    """The manifest over ``files``; the bundle version is a content hash of them."""
    hashes = {name: hashlib.sha256(data).hexdigest() for name, data in sorted(files.items())}
    version = hashlib.sha256(
        "".join(f"{n}:{h}\n" for n, h in hashes.items()).encode()
    ).hexdigest()[:12]
    return BundleManifest(
        mission=mission,
        bundle_version=version,
        created_utc=created_utc or dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        packages=package_versions(),
        validation=validation,
        forced=validation.forced,
        observation_size=obs_size,
        action_names=tuple(action_names),
        files=hashes,
        note=note,
    )


def write_bundle(
    files: dict[str, bytes], manifest: BundleManifest, directory: Path, archive: Path | None
) -> None:
    """Write the bundle directory (files + ``manifest.json``) and optionally its archive.

    The archive is a tar of the same files, sorted, with zeroed times and owners, compressed
    with zstd: the same bundle gives the same bytes.
    """
    import zstandard

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    everything = {**files, layout.MANIFEST: _json(manifest)}
    for name, data in everything.items():
        (directory / name).write_bytes(data)
    if archive is None:
        return
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w", format=tarfile.PAX_FORMAT) as tar:
        for name in sorted(everything):
            info = tarfile.TarInfo(name)
            info.size = len(everything[name])
            info.mode = 0o644
            tar.addfile(info, io.BytesIO(everything[name]))
    Path(archive).write_bytes(zstandard.ZstdCompressor(level=10).compress(buf.getvalue()))
