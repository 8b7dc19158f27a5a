"""Ed25519 verification of drop-in updates (PyNaCl), and the bundle's identity.

The ground signs with ``pipeline keygen`` / ``pipeline update make`` (``pipeline/signing.py``);
the public half ships in the bundle as :data:`PUBLIC_KEY_FILE`::

    {"algorithm": "ed25519", "key_id": "<16 hex>", "public_key": "<64 hex>"}

The bundle's identity (:func:`bundle_id`) is the sha256 of its ``manifest.json``, which itself
holds the sha256 of every bundle file, so an update names exactly the bundle it was built for.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import nacl.exceptions
import nacl.signing

from flight_bundle.bundle import read_files
from schemas.errors import BundleError, UpdateError
from schemas.update import UpdateManifest, canonical_bytes

#: File in the bundle directory holding the ground's public key.
PUBLIC_KEY_FILE = "update_key.json"

#: The bundle manifest whose hash is the bundle's identity.
BUNDLE_MANIFEST = "manifest.json"


def key_id(public_key: bytes) -> str:
    """First 16 hex digits of sha256 of the raw 32-byte public key."""
    return hashlib.sha256(public_key).hexdigest()[:16]


def bundle_id(bundle: Path | dict[str, bytes]) -> str:
    """The bundle's identity: sha256 (hex, 64 digits) of its ``manifest.json``.

    Args:
        bundle: A bundle directory or archive, or its files as read by ``read_files``.
    """
    files = bundle_files(bundle)
    if BUNDLE_MANIFEST not in files:
        raise UpdateError(
            f"{bundle if isinstance(bundle, Path) else 'bundle'}: no {BUNDLE_MANIFEST} to "
            "identify the bundle by; hint: point at a bundle written by the bundle stage"
        )
    return hashlib.sha256(files[BUNDLE_MANIFEST]).hexdigest()


def bundle_files(bundle: Path | str | dict[str, bytes]) -> dict[str, bytes]:
    """A bundle's files (directory or archive) by name, as ``flight_bundle.bundle`` reads them."""
    if isinstance(bundle, dict):
        return bundle
    try:
        return read_files(Path(bundle))
    except BundleError as exc:
        raise UpdateError(str(exc)) from exc


@dataclass(frozen=True)
class PublicKey:
    """The ground's verification key as the bundle ships it."""

    key_id: str
    verify_key: nacl.signing.VerifyKey

    @classmethod
    def from_json(cls, text: str, where: str) -> PublicKey:
        try:
            data = json.loads(text)
            if data.get("algorithm") != "ed25519":
                raise ValueError(f"algorithm: expected 'ed25519', got {data.get('algorithm')!r}")
            raw = bytes.fromhex(data["public_key"])
            if len(raw) != 32:
                raise ValueError(f"public_key: expected 32 bytes (64 hex), got {len(raw)} bytes")
            vk = nacl.signing.VerifyKey(raw)
        except (ValueError, KeyError, TypeError, AttributeError) as exc:
            raise UpdateError(
                f"{where}: not an Ed25519 public key file ({exc}); hint: the bundle stage writes "
                "it with pipeline.signing.public_key_for_bundle()"
            ) from exc
        kid = key_id(raw)
        if data.get("key_id", kid) != kid:
            raise UpdateError(
                f"{where}: key_id: expected {kid} (sha256 of the key), got {data.get('key_id')!r}"
            )
        return cls(key_id=kid, verify_key=vk)

    def to_json(self) -> str:
        return json.dumps(
            {"algorithm": "ed25519", "key_id": self.key_id,
             "public_key": bytes(self.verify_key).hex()},
            indent=2,
        ) + "\n"


def load_public_key(bundle: Path | dict[str, bytes]) -> PublicKey | None:
    """The ground key shipped in a bundle (directory, archive or files), None without one."""
    files = bundle_files(bundle)
    if PUBLIC_KEY_FILE not in files:
        return None
    try:
        text = files[PUBLIC_KEY_FILE].decode("utf-8")
    except UnicodeDecodeError as exc:
        raise UpdateError(f"bundle: {PUBLIC_KEY_FILE}: not UTF-8 text") from exc
    return PublicKey.from_json(text, f"bundle: {PUBLIC_KEY_FILE}")


def verify_manifest(manifest: UpdateManifest, key: PublicKey, where: str) -> None:
    """Check the manifest's Ed25519 signature with the bundle's ground key.

    Raises:
        UpdateError: unsigned, signed by another key, or a signature that does not verify.
    """
    if not manifest.signature:
        raise UpdateError(f"{where}: signature: the manifest is unsigned; hint: build it with "
                          "`pipeline update make ... --key KEY`")
    if manifest.key_id != key.key_id:
        raise UpdateError(
            f"{where}: key_id: signed by key {manifest.key_id}, the bundle trusts {key.key_id}; "
            "hint: sign with the key whose public half was bundled"
        )
    try:
        key.verify_key.verify(canonical_bytes(manifest.signed_body()),
                              bytes.fromhex(manifest.signature))
    except nacl.exceptions.BadSignatureError as exc:
        raise UpdateError(
            f"{where}: signature: does not verify with key {key.key_id} (the manifest was "
            "altered after signing, or signed by someone else)"
        ) from exc
