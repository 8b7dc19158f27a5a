"""Ground-side signing of drop-in updates: key pairs, signed update directories.

Keys live in a directory (``pipeline keygen --out DIR``)::

    DIR/update_key.secret   # Ed25519 seed (hex), mode 0600: never leaves the ground
    DIR/update_key.json     # the public half, in the form the bundle ships
    DIR/operators/NAME.secret, NAME.json   # one approval key pair per operator
                                           # (``pipeline keygen --operator NAME --out DIR``)

The mission's update key signs policy, translator, config and hook updates (promotion and
demotion are config updates); an operator's key signs that operator's approvals only.

The bundle stage embeds the public half by calling :func:`public_key_for_bundle` and writing
the returned text as ``flight_bundle.updates.signature.PUBLIC_KEY_FILE`` in the bundle directory.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
from collections.abc import Sequence
from pathlib import Path

import nacl.signing

from flight_bundle.updates.signature import (
    BUNDLE_MANIFEST,
    PUBLIC_KEY_FILE,
    PublicKey,
    bundle_id,
    key_id,
)
from flight_bundle.updates.signature import bundle_files as _files
from schemas.bundle import AuthoritySettings
from schemas.errors import UpdateError
from schemas.update import (
    KIND_FILES,
    MANIFEST_NAME,
    OPERATOR_NAME,
    UPDATE_KINDS,
    UPDATES_FILE,
    ActionPhase,
    ApprovalSettings,
    BundleUpdateSettings,
    OperatorKey,
    RuntimeConfigUpdate,
    UpdateFile,
    UpdateLimits,
    UpdateManifest,
)
from schemas.update import canonical_bytes as _canonical

SECRET_FILE = "update_key.secret"
#: Folder of the key directory holding one approval key pair per operator.
OPERATORS_DIR = "operators"

#: Where the bundle stage looks for the ground key pair unless told otherwise.
KEY_DIR_ENV = "CUBESAT_UPDATE_KEY_DIR"
DEFAULT_KEY_DIR = Path("keys")


def keygen(out_dir: Path, *, overwrite: bool = False) -> PublicKey:
    """Make an Ed25519 key pair in ``out_dir`` (secret file mode 0600).

    Raises:
        UpdateError: a key already exists there and ``overwrite`` is False.
    """
    out_dir = Path(out_dir)
    secret = out_dir / SECRET_FILE
    if secret.exists() and not overwrite:
        raise UpdateError(
            f"{secret}: a signing key already exists; hint: pass --force to replace it (every "
            "bundle that trusts the old key will refuse updates signed with the new one)"
        )
    pub = _new_secret(secret)
    (out_dir / PUBLIC_KEY_FILE).write_text(pub.to_json(), encoding="utf-8")
    return pub


def _new_secret(secret: Path) -> PublicKey:
    """A fresh Ed25519 key: the secret half written to ``secret`` (mode 0600 from creation on),
    the public half returned."""
    secret.parent.mkdir(parents=True, exist_ok=True)
    sk = nacl.signing.SigningKey.generate()
    fd = os.open(secret, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as fh:
        fh.write(bytes(sk).hex() + "\n")
    os.chmod(secret, 0o600)
    return PublicKey(key_id=key_id(bytes(sk.verify_key)), verify_key=sk.verify_key)


def operator_keygen(key_dir: Path, name: str, *, overwrite: bool = False) -> PublicKey:
    """Make operator ``name``'s approval key pair in ``key_dir/operators/`` (secret mode 0600).

    The public half (``NAME.json``) is what the bundle (:func:`update_files_for_bundle`) or a
    config update (:func:`operator_keys`) lists under ``approvals.operators``.

    Raises:
        UpdateError: a bad name, or a key for ``name`` exists and ``overwrite`` is False.
    """
    if not OPERATOR_NAME.match(name):
        raise UpdateError(f"keygen --operator: {name!r} is not a plain name (letters, digits, "
                          "'._-', at most 32 characters)")
    folder = Path(key_dir) / OPERATORS_DIR
    secret = folder / f"{name}.secret"
    if secret.exists() and not overwrite:
        raise UpdateError(f"{secret}: operator {name!r} already has a key; hint: pass --force "
                          "to replace it (then send the new public key in a config update)")
    pub = _new_secret(secret)
    body = {**json.loads(pub.to_json()), "operator": name}
    (folder / f"{name}.json").write_text(json.dumps(body, indent=2) + "\n", encoding="utf-8")
    return pub


def operator_keys(key_dir: Path | None = None) -> dict[str, OperatorKey]:
    """The operators' public keys found in ``key_dir/operators/*.json`` (name -> key).

    Args:
        key_dir: Key directory; default ``$CUBESAT_UPDATE_KEY_DIR`` or ``./keys``.

    Raises:
        UpdateError: a public key file that cannot be read.
    """
    if key_dir is None:
        key_dir = Path(os.environ.get(KEY_DIR_ENV) or DEFAULT_KEY_DIR)
    folder = Path(key_dir) / OPERATORS_DIR
    keys: dict[str, OperatorKey] = {}
    if not folder.is_dir():
        return keys
    for path in sorted(folder.glob("*.json")):
        pub = PublicKey.from_json(path.read_text(encoding="utf-8"), str(path))
        keys[path.stem] = OperatorKey(public_key=bytes(pub.verify_key).hex())
    return keys


def load_signing_key(path: Path) -> nacl.signing.SigningKey:
    """Read a secret key: the ``update_key.secret`` file or the directory holding it."""
    path = Path(path)
    if path.is_dir():
        path = path / SECRET_FILE
    try:
        raw = bytes.fromhex(path.read_text(encoding="utf-8").strip())
    except OSError as exc:
        raise UpdateError(
            f"{path}: cannot read the signing key ({exc.strerror}); hint: make one with "
            "`pipeline keygen --out DIR`"
        ) from exc
    except ValueError as exc:
        raise UpdateError(f"{path}: expected a 64-hex-digit Ed25519 seed, got other text") from exc
    if len(raw) != 32:
        raise UpdateError(f"{path}: expected a 32-byte Ed25519 seed, got {len(raw)} bytes")
    return nacl.signing.SigningKey(raw)


def public_key_for_bundle(key_dir: Path | None = None, *, create: bool = True) -> str:
    """The text of the bundle's ``update_key.json`` (the ground's public key).

    Called by the bundle stage, which writes the text to
    ``bundle_dir / flight_bundle.updates.signature.PUBLIC_KEY_FILE`` before it hashes the bundle.

    Args:
        key_dir: Key directory; default ``$CUBESAT_UPDATE_KEY_DIR`` or ``./keys``.
        create: Make a key pair there when none exists (a fresh clone's first ``pipeline run``).

    Raises:
        UpdateError: no key pair there and ``create`` is False, or the key is unreadable.
    """
    if key_dir is None:
        key_dir = Path(os.environ.get(KEY_DIR_ENV) or DEFAULT_KEY_DIR)
    key_dir = Path(key_dir)
    if not (key_dir / SECRET_FILE).exists():
        if not create:
            raise UpdateError(
                f"{key_dir}: no ground signing key; hint: `pipeline keygen --out {key_dir}`"
            )
        keygen(key_dir)
    sk = load_signing_key(key_dir)
    return PublicKey(key_id=key_id(bytes(sk.verify_key)), verify_key=sk.verify_key).to_json()


def update_files_for_bundle(
    hooks_enabled: bool = False,
    key_dir: Path | None = None,
    limits: UpdateLimits | None = None,
    approvals: ApprovalSettings | None = None,
) -> dict[str, bytes]:
    """The bundle files of the update system, for the bundle stage to add before hashing.

    Returns ``{"update_key.json": ..., "updates.json": ...}``: the ground public key
    (:func:`public_key_for_bundle`) and :class:`schemas.update.BundleUpdateSettings`
    (``hooks_enabled`` from ``bundle.hooks_enabled``, the watcher limits, and the approval
    settings: by default the operators of ``key_dir/operators/`` with the default bounds).
    """
    if approvals is None:
        approvals = ApprovalSettings(operators=operator_keys(key_dir))
    settings = BundleUpdateSettings(hooks_enabled=hooks_enabled, limits=limits or UpdateLimits(),
                                    approvals=approvals)
    return {
        PUBLIC_KEY_FILE: public_key_for_bundle(key_dir).encode(),
        UPDATES_FILE: (json.dumps(settings.model_dump(mode="json"), indent=2, sort_keys=True)
                       + "\n").encode(),
    }


def _bundle_mission(bundle: Path) -> str:
    path = bundle / BUNDLE_MANIFEST
    try:
        manifest = json.loads(_files(bundle)[BUNDLE_MANIFEST])
        mission = manifest["mission"]
    except (UpdateError, ValueError, KeyError, TypeError) as exc:
        raise UpdateError(
            f"{path}: mission: cannot read the bundle's mission name ({exc}); hint: --bundle "
            "must be a bundle directory written by `pipeline run`"
        ) from exc
    return str(mission)


def sign_manifest(manifest: UpdateManifest, sk: nacl.signing.SigningKey) -> UpdateManifest:
    """Return the manifest with its Ed25519 signature filled in."""
    body = manifest.signed_body()
    sig = sk.sign(_canonical(body)).signature.hex()
    return UpdateManifest.model_validate({**body, "signature": sig})


def make_update(
    kind: str,
    files: Sequence[Path],
    *,
    bundle: Path,
    key: Path,
    out_dir: Path,
    version: int | None = None,
    description: str = "",
    check: bool = True,
) -> UpdateManifest:
    """Build a signed update directory ready to drop into the exchange directory.

    Each input file is copied under the name its kind expects (``policy.npz``,
    ``translator.json``, ``runtime_config.json``, ``hook.py``, ``approvals.json``). Before
    anything is signed, the files are validated by the code the satellite runs
    (:func:`check_update`).

    Args:
        kind: ``policy``, ``translator``, ``config``, ``hook`` or ``approval``.
        files: The input files, one per expected name (in that order).
        bundle: The bundle directory the update is for (mission and identity come from it).
        key: The signing key (file or key directory); for ``approval`` an operator's key.
        out_dir: The update directory to write (must not exist or be empty).
        version: Update version; default the current UNIX time in seconds, which grows on its
            own from one update to the next.
        description: One line for the operators.
        check: Validate the files first (False only to build hostile updates in tests).

    Raises:
        UpdateError: unknown kind, wrong number of files, unreadable input, key mismatch,
            or files the satellite would refuse (the message names the input file).
    """
    if kind not in UPDATE_KINDS:
        raise UpdateError(f"update make: KIND: expected one of {list(UPDATE_KINDS)}, got {kind!r}")
    names = KIND_FILES[kind]
    if len(files) != len(names):
        raise UpdateError(
            f"update make: FILES: a {kind} update takes {len(names)} file(s) {list(names)}, "
            f"got {len(files)}"
        )
    contents: dict[str, bytes] = {}
    for src, name in zip(files, names, strict=True):
        try:
            contents[name] = Path(src).read_bytes()
        except OSError as exc:
            raise UpdateError(f"{src}: cannot read ({exc.strerror})") from exc
    return sign_update(kind, contents, bundle=bundle, key=key, out_dir=out_dir, version=version,
                       description=description, check=check,
                       sources=dict(zip(names, files, strict=True)))


def sign_update(
    kind: str,
    contents: dict[str, bytes],
    *,
    bundle: Path,
    key: Path,
    out_dir: Path,
    version: int | None = None,
    description: str = "",
    check: bool = True,
    sources: dict[str, Path] | None = None,
    operators: ApprovalSettings | None = None,
) -> UpdateManifest:
    """:func:`make_update` from file contents already in memory (name -> bytes).

    Args:
        operators: For ``approval``: the approval settings in force onboard, when a config
            update changed the bundle's (default: the bundle's ``updates.json``).
        sources: Name -> input path, for messages.

    Raises:
        UpdateError: as :func:`make_update`.
    """
    if kind not in UPDATE_KINDS:
        raise UpdateError(f"update make: KIND: expected one of {list(UPDATE_KINDS)}, got {kind!r}")
    if sorted(contents) != sorted(KIND_FILES[kind]):
        raise UpdateError(f"update make: a {kind} update carries exactly "
                          f"{list(KIND_FILES[kind])}, got {sorted(contents)}")
    bundle = Path(bundle)
    sk = load_signing_key(key)
    signer = key_id(bytes(sk.verify_key))
    bundle_files = _files(bundle)
    if kind == "approval":
        settings = operators or _bundle_settings(bundle_files, bundle).approvals
        if settings.operator_of(signer) is None:
            raise UpdateError(
                f"{key}: key {signer} is no operator's approval key in bundle {bundle} (its "
                f"operators: {sorted(settings.operators) or 'none'}); the satellite would refuse "
                "these approvals (hint: `pipeline keygen --operator NAME`, then list the key "
                "in the bundle or in a config update's approvals.operators)"
            )
    elif PUBLIC_KEY_FILE in bundle_files:
        trusted = PublicKey.from_json(bundle_files[PUBLIC_KEY_FILE].decode(),
                                      f"{bundle}: {PUBLIC_KEY_FILE}")
        if trusted.key_id != signer:
            raise UpdateError(
                f"{key}: key {signer} is not the one bundle {bundle} trusts "
                f"({trusted.key_id}); the satellite would refuse this update"
            )
    out_dir = Path(out_dir)
    if out_dir.exists() and any(out_dir.iterdir()):
        raise UpdateError(f"{out_dir}: --out exists and is not empty; hint: pick a new directory")
    if kind == "approval":
        if check:
            _check_approvals(contents["approvals.json"], settings, signer,
                             (sources or {}).get("approvals.json", "approvals.json"))
    elif check:
        check_update(kind, contents, bundle, sources=sources)
    entries: list[UpdateFile] = []
    staged = out_dir.with_name(out_dir.name + ".partial")
    shutil.rmtree(staged, ignore_errors=True)
    staged.mkdir(parents=True)
    for name, data in contents.items():
        (staged / name).write_bytes(data)
        entries.append(
            UpdateFile(name=name, size=len(data), sha256=hashlib.sha256(data).hexdigest())
        )
    manifest = UpdateManifest(
        kind=kind,  # type: ignore[arg-type]
        mission=_bundle_mission(bundle),
        bundle_id=bundle_id(bundle_files),
        version=int(time.time()) if version is None else version,
        created_utc=time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        description=description,
        files=tuple(entries),
        key_id=signer,
    )
    signed = sign_manifest(manifest, sk)
    (staged / MANIFEST_NAME).write_text(
        json.dumps(signed.model_dump(mode="json"), indent=2) + "\n", encoding="utf-8"
    )
    if out_dir.exists():
        out_dir.rmdir()
    staged.rename(out_dir)
    return signed


def _check_approvals(data: bytes, settings: ApprovalSettings, signer: str,
                     where: Path | str) -> None:
    """The checks the satellite makes of an approval file before it looks at the decisions
    (:func:`flight_bundle.updates.validation.parse_approvals`), and the operator's name."""
    from flight_bundle.updates.validation import parse_approvals

    try:
        approvals = parse_approvals(data, settings)
    except UpdateError as exc:
        raise UpdateError(f"{where}: refused before signing, the satellite would refuse it: "
                          f"{exc}") from exc
    name = settings.operator_of(signer)
    others = sorted({a.operator for a in approvals} - {name})
    if others:
        raise UpdateError(f"{where}: approvals by {others} cannot be signed with {name!r}'s key; "
                          "every approval in a file is by the operator who signs it")


def _bundle_settings(files: dict[str, bytes], bundle: Path) -> BundleUpdateSettings:
    try:
        return (BundleUpdateSettings.model_validate_json(files[UPDATES_FILE])
                if UPDATES_FILE in files else BundleUpdateSettings())
    except ValueError as exc:
        raise UpdateError(f"{bundle}: {UPDATES_FILE}: invalid ({str(exc)[:300]})") from exc


def authority_update(phases: dict[str, ActionPhase], default: str = "recommend",
                     **other: object) -> RuntimeConfigUpdate:
    """A config update setting every action's authority from its phase, with the phases.

    Args:
        phases: Action -> :class:`ActionPhase` (its phase is the authority it gets).
        default: Authority of the actions not named.
        **other: Further :class:`RuntimeConfigUpdate` fields (``downlink``, ``updates``,
            ``approvals``).
    """
    authority = AuthoritySettings(default=default,  # type: ignore[arg-type]
                                  actions={a: p.phase for a, p in phases.items()})
    return RuntimeConfigUpdate.model_validate(
        {"authority": authority, "phases": dict(phases), **other})


def make_config_update(
    config: RuntimeConfigUpdate,
    *,
    bundle: Path,
    key: Path,
    out_dir: Path,
    version: int | None = None,
    description: str = "",
) -> UpdateManifest:
    """Write the signed ``config`` update carrying ``config`` (what ``pipeline update make
    config`` does from a file), checked first with the satellite's own code.

    The authority update of a promotion or demotion is ``make_config_update(
    authority_update({action: ActionPhase(...), ...}), bundle=..., key=..., out_dir=...)``.

    Args:
        config: The runtime config (:func:`authority_update` builds one from phases).
        bundle: The flying bundle.
        key: The mission's update key (file or key directory).
        out_dir: The update directory to write.
        version: Config update version; default the UNIX time in seconds. It must be above
            the last config version the satellite took: two config updates within one second
            need explicit versions.
        description: One line for the operators.

    Raises:
        UpdateError: as :func:`make_update`.
    """
    body = json.dumps(config.model_dump(mode="json", exclude_none=True), indent=2,
                      sort_keys=True) + "\n"
    return sign_update("config", {"runtime_config.json": body.encode()}, bundle=bundle, key=key,
                       out_dir=out_dir, version=version, description=description)


def check_update(kind: str, files: dict[str, bytes], bundle: Path,
                 sources: dict[str, Path] | None = None) -> None:
    """Validate an update's files with the satellite's own code, before they are signed.

    The same checks as onboard (:func:`flight_bundle.updates.validation.build_changes`:
    archive structure and decompressed size against the bundle's limits, array dtypes and
    shapes against its observation and action specs, finite weights, schemas), then for a
    policy the onboard dry run on sampled observations
    (:func:`flight_bundle.updates.validation.check_policy`; the recent-telemetry part of it
    can only run onboard).

    Args:
        kind: The update's kind.
        files: Its files by the names the kind expects.
        bundle: The flying bundle.
        sources: Name -> input path, for the message.

    Raises:
        UpdateError: ``INPUT: refused before signing: ...``, naming the input file.
    """
    import numpy as np

    from flight_bundle.bundle import load_bundle
    from flight_bundle.updates.validation import build_changes, check_policy
    from schemas.errors import PipelineError

    try:
        flying = load_bundle(bundle)
        settings = (BundleUpdateSettings.model_validate_json(flying.files[UPDATES_FILE])
                    if UPDATES_FILE in flying.files else BundleUpdateSettings())
    except (PipelineError, ValueError) as exc:
        raise UpdateError(f"update make: --bundle {bundle}: cannot be loaded to check the "
                          f"update against it ({str(exc)[:300]})") from exc
    limits = settings.limits
    sources = sources or {}
    for name, data in files.items():
        if len(data) > limits.max_file_bytes:
            raise UpdateError(f"{sources.get(name, name)}: {len(data)} bytes, more than the "
                              f"bundle's max_file_bytes {limits.max_file_bytes}; the satellite "
                              "would refuse it")
    if sum(len(d) for d in files.values()) > limits.max_update_bytes:
        raise UpdateError(f"update make: files add up to {sum(len(d) for d in files.values())} "
                          f"bytes, more than the bundle's max_update_bytes "
                          f"{limits.max_update_bytes}; the satellite would refuse it")
    try:
        changes = build_changes(kind, files, flying, limits)
        if changes.policy is not None:
            check_policy(changes.policy, [], "new policy", limits.dry_run_samples,
                         np.random.default_rng(0))
    except PipelineError as exc:
        text = str(exc)
        named = sorted((n for n in files if n in text), key=text.index) or list(files)
        where = str(sources.get(named[0], named[0]))
        raise UpdateError(f"{where}: refused before signing, the satellite would refuse it: "
                          f"{text}") from exc
