"""Loading a flight bundle: read every file, check every hash, then parse.

A bundle is a directory or a single-file ``.tar.zst`` archive of one. :func:`load_bundle` reads
all of it into memory, refuses it if any file is missing, extra, or does not match its sha256
in ``manifest.json``, and only then parses the specs and the policy arrays.
"""

from __future__ import annotations

import hashlib
import io
import json
import tarfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeVar

from pydantic import BaseModel, ValidationError

from flight_bundle.inference import NumpyPolicy, check_shapes
from flight_bundle.npz import read_arrays
from schemas import bundle as layout
from schemas.bundle import AuthoritySettings, BundleManifest, DownlinkConfig, PolicyMeta
from schemas.errors import BundleError
from schemas.specs import ActionSpec, ObservationSpec
from schemas.telemetry import TranslatorConfig

ARCHIVE_SUFFIX = ".tar.zst"
#: Refuse archives that would decompress to more than this (a zip bomb is not a bundle).
MAX_BUNDLE_BYTES = 256 * 1024 * 1024
#: Most arrays in a bundle's ``policy.npz``.
MAX_POLICY_ARRAYS = 256
_Model = TypeVar("_Model", bound=BaseModel)


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


@dataclass(frozen=True)
class Bundle:
    """A verified flight bundle, parsed.

    Attributes:
        source: Where it was loaded from.
        manifest: The manifest (hashes already checked).
        policy: The numpy policy.
        observation_spec: The observation the policy consumes.
        action_spec: The actions the policy chooses from.
        translator: The telemetry translator's config.
        instructions: Operator instructions per action name.
        authority: Authority per action.
        downlink: Downlink settings.
        files: Every verified file by relative path (for the parts that ship their own files,
            e.g. the update watcher's ``update_key.json``), manifest included.
    """

    source: Path
    manifest: BundleManifest
    policy: NumpyPolicy
    observation_spec: ObservationSpec
    action_spec: ActionSpec
    translator: TranslatorConfig
    instructions: dict[str, tuple[str, ...]]
    authority: AuthoritySettings
    downlink: DownlinkConfig
    files: dict[str, bytes] = field(default_factory=dict, repr=False)


def read_files(path: Path) -> dict[str, bytes]:
    """Every file of a bundle directory or archive, by relative path.

    Raises:
        BundleError: the path does not exist, is not a bundle, or holds unsafe entries.
    """
    path = Path(path)
    if path.is_dir():
        files = {}
        for p in sorted(path.rglob("*")):
            if p.is_symlink():
                raise BundleError(f"{path}: {p.relative_to(path)}: symbolic links are refused")
            if p.is_file():
                files[p.relative_to(path).as_posix()] = p.read_bytes()
        return files
    if path.is_file():
        return _read_archive(path)
    raise BundleError(f"{path}: no such bundle (expected a directory or a {ARCHIVE_SUFFIX} file)")


def _read_archive(path: Path) -> dict[str, bytes]:
    import zstandard

    try:
        with path.open("rb") as fh:
            reader = zstandard.ZstdDecompressor().stream_reader(fh)
            raw = reader.read(MAX_BUNDLE_BYTES + 1)
    except zstandard.ZstdError as exc:
        raise BundleError(
            f"{path}: not a zstd-compressed bundle archive ({exc}); "
            f"expected a {ARCHIVE_SUFFIX} written by the bundle stage"
        ) from exc
    if len(raw) > MAX_BUNDLE_BYTES:
        raise BundleError(f"{path}: archive expands past {MAX_BUNDLE_BYTES} bytes; refused")
    files: dict[str, bytes] = {}
    try:
        with tarfile.open(fileobj=io.BytesIO(raw), mode="r:") as tar:
            for member in tar.getmembers():
                name = member.name.removeprefix("./")
                if member.isdir():
                    continue
                if not member.isfile():
                    raise BundleError(f"{path}: {name}: only regular files are allowed")
                if name.startswith("/") or ".." in name.split("/"):
                    raise BundleError(f"{path}: {name}: path escapes the bundle; refused")
                extracted = tar.extractfile(member)
                files[name] = extracted.read() if extracted else b""
    except tarfile.TarError as exc:
        raise BundleError(f"{path}: damaged bundle archive ({exc})") from exc
    return files


def verify_files(files: dict[str, bytes], where: str) -> BundleManifest:
    """Check the manifest against the files: every hash, nothing missing, nothing extra.

    Raises:
        BundleError: naming every file that is missing, extra, or altered.
    """
    if layout.MANIFEST not in files:
        raise BundleError(f"{where}: no {layout.MANIFEST}; this is not a flight bundle")
    manifest = _parse(BundleManifest, files[layout.MANIFEST], where, layout.MANIFEST)
    if manifest.format != layout.BUNDLE_FORMAT:
        raise BundleError(
            f"{where}: {layout.MANIFEST}: format {manifest.format}, this runtime reads format "
            f"{layout.BUNDLE_FORMAT}; rebuild the bundle with a matching pipeline"
        )
    problems = []
    for name, digest in sorted(manifest.files.items()):
        if name not in files:
            problems.append(f"{name}: listed in the manifest but missing")
        elif sha256(files[name]) != digest:
            problems.append(
                f"{name}: sha256 {sha256(files[name])[:16]}... does not match the manifest's "
                f"{digest[:16]}... (the file was altered)"
            )
    for name in sorted(set(files) - set(manifest.files) - {layout.MANIFEST}):
        problems.append(f"{name}: not listed in the manifest (unexpected file)")
    for name in layout.REQUIRED_FILES:
        if name not in manifest.files:
            problems.append(f"{name}: required file not in the manifest")
    if problems:
        raise BundleError(f"{where}: bundle refused: " + "; ".join(problems))
    return manifest


def _parse(model: type[_Model], data: bytes, where: str, name: str) -> _Model:
    try:
        return model.model_validate(json.loads(data))
    except (ValueError, ValidationError) as exc:
        raise BundleError(f"{where}: {name}: invalid ({exc})") from exc


def load_bundle(path: str | Path) -> Bundle:
    """Load a bundle directory or archive, verifying every file's sha256 first.

    Raises:
        BundleError: missing, tampered, extra or inconsistent files, with the reason.
    """
    path = Path(path)
    where = str(path)
    files = read_files(path)
    manifest = verify_files(files, where)
    obs = _parse(ObservationSpec, files[layout.OBSERVATION_SPEC], where, layout.OBSERVATION_SPEC)
    actions = _parse(ActionSpec, files[layout.ACTION_SPEC], where, layout.ACTION_SPEC)
    translator = _parse(TranslatorConfig, files[layout.TRANSLATOR], where, layout.TRANSLATOR)
    meta = _parse(PolicyMeta, files[layout.POLICY_META], where, layout.POLICY_META)
    authority = _parse(AuthoritySettings, files[layout.AUTHORITY], where, layout.AUTHORITY)
    downlink = _parse(DownlinkConfig, files[layout.DOWNLINK], where, layout.DOWNLINK)
    try:
        raw_instr = json.loads(files[layout.INSTRUCTIONS])
        instructions = {str(k): tuple(str(x) for x in v) for k, v in raw_instr.items()}
    except (ValueError, AttributeError, TypeError) as exc:
        raise BundleError(f"{where}: {layout.INSTRUCTIONS}: invalid ({exc})") from exc
    try:
        arrays = read_arrays(files[layout.POLICY_ARRAYS], layout.POLICY_ARRAYS,
                             max_entries=MAX_POLICY_ARRAYS, max_bytes=MAX_BUNDLE_BYTES,
                             expect=lambda shapes: check_shapes(meta, shapes, exact=False))
        policy = NumpyPolicy(meta, arrays)
    except BundleError as exc:
        raise BundleError(f"{where}: {exc}") from exc
    check_consistent(where, manifest, obs, actions, meta, instructions, authority)
    return Bundle(
        source=path,
        manifest=manifest,
        policy=policy,
        observation_spec=obs,
        action_spec=actions,
        translator=translator,
        instructions=instructions,
        authority=authority,
        downlink=downlink,
        files=files,
    )


def check_consistent(
    where: str,
    manifest: BundleManifest,
    obs: ObservationSpec,
    actions: ActionSpec,
    meta: PolicyMeta,
    instructions: dict[str, tuple[str, ...]],
    authority: AuthoritySettings,
) -> None:
    """The specs, the policy and the manifest must name the same observation and actions."""
    problems = []
    if tuple(meta.observation_names) != obs.names:
        problems.append(
            f"policy.json observation_names {list(meta.observation_names)} differ from "
            f"observation_spec.json {list(obs.names)}"
        )
    if tuple(meta.action_names) != actions.names:
        problems.append(
            f"policy.json action_names {list(meta.action_names)} differ from "
            f"action_spec.json {list(actions.names)}"
        )
    if tuple(manifest.action_names) != actions.names or manifest.observation_size != obs.size:
        problems.append("manifest.json action_names/observation_size differ from the specs")
    if set(instructions) != set(actions.names):
        problems.append(
            f"instructions.json covers {sorted(instructions)}, actions are {list(actions.names)}"
        )
    unknown = sorted(set(authority.actions) - set(actions.names))
    if unknown:
        problems.append(f"authority.json names unknown actions {unknown}")
    if problems:
        raise BundleError(f"{where}: inconsistent bundle: " + "; ".join(problems))
