"""Drop-in update manifests and the limits the onboard watcher enforces (unit-free).

An update is one directory dropped into the flight bundle's exchange directory::

    exchange/policy-0007/
        update.json      # this manifest, signed with the ground's Ed25519 key
        policy.npz       # the files it lists, each with its size and sha256

The signature covers the canonical JSON of every manifest field except ``signature`` itself
(:func:`canonical_bytes`), so the kind, the target mission and bundle, the version and every
file's hash are all signed. The module imports pydantic alone so that the onboard runtime can
use it.
"""

from __future__ import annotations

import json
import re
from typing import Any, Literal

from pydantic import Field, field_validator, model_validator

from schemas.bundle import AuthoritySettings, DownlinkConfig
from schemas.specs import Frozen

#: Manifest file name inside an update directory.
MANIFEST_NAME = "update.json"

#: Manifest format understood by this runtime; a newer one is refused with a hint.
FORMAT_VERSION = 1

UpdateKind = Literal["policy", "translator", "config", "hook"]
UPDATE_KINDS: tuple[str, ...] = ("policy", "translator", "config", "hook")

#: Plain names only: no separators, no leading dot, no "..", at most 64 characters.
SAFE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")

#: The files each kind must carry (exact names); extra files are refused.
KIND_FILES: dict[str, tuple[str, ...]] = {
    "policy": ("policy.npz", "policy.json"),
    "translator": ("translator.json",),
    "config": ("runtime_config.json",),
    "hook": ("hook.py",),
}


def safe_name(name: str) -> bool:
    """True for a plain file name that cannot climb out of its directory."""
    return bool(SAFE_NAME.match(name)) and ".." not in name


class UpdateFile(Frozen):
    """One file of an update.

    Attributes:
        name: Plain file name inside the update directory (no path separators).
        size: [byte] Exact size.
        sha256: Lower-case hex digest of the content.
    """

    name: str
    size: int = Field(ge=0)
    sha256: str = Field(pattern=r"^[0-9a-f]{64}$")

    @field_validator("name")
    @classmethod
    def _plain(cls, v: str) -> str:
        if not safe_name(v):
            raise ValueError(
                f"file name {v!r} is not a plain name (letters, digits, '._-', no '..', "
                "no '/', at most 64 characters)"
            )
        return v


class UpdateManifest(Frozen):
    """The signed description of one drop-in update.

    Attributes:
        format: Manifest format version (:data:`FORMAT_VERSION`).
        kind: ``policy``, ``translator``, ``config`` (runtime config) or ``hook`` (script).
        mission: Mission name the update is for; another mission's update is refused.
        bundle_id: Identity of the target bundle (:func:`flight_bundle.updates.signature.bundle_id`).
        version: Must be greater than every version of this kind seen before.
        created_utc: ISO-8601 time the ground built it (informational).
        description: One line for the operators.
        files: The files, each with size and sha256.
        key_id: Which ground key signed it (first 16 hex digits of sha256 of the public key).
        signature: Ed25519 signature (hex) over :func:`canonical_bytes` of the other fields.
    """

    format: int = FORMAT_VERSION
    kind: UpdateKind
    mission: str = Field(min_length=1, max_length=64)
    bundle_id: str = Field(pattern=r"^[0-9a-f]{16,64}$")
    version: int = Field(ge=1, lt=2**63)
    created_utc: str = Field(default="", max_length=40)
    description: str = Field(default="", max_length=200)
    files: tuple[UpdateFile, ...] = Field(min_length=1, max_length=16)
    key_id: str = Field(pattern=r"^[0-9a-f]{16}$")
    signature: str = Field(default="", pattern=r"^([0-9a-f]{128})?$")

    @model_validator(mode="after")
    def _files_fit_kind(self) -> UpdateManifest:
        if self.format != FORMAT_VERSION:
            raise ValueError(
                f"manifest format {self.format} is not understood (this runtime reads format "
                f"{FORMAT_VERSION}); rebuild the update with a matching `pipeline update make`"
            )
        names = [f.name for f in self.files]
        if len(set(names)) != len(names):
            raise ValueError(f"files listed twice: {sorted(n for n in names if names.count(n) > 1)}")
        expected = KIND_FILES[self.kind]
        if sorted(names) != sorted(expected):
            raise ValueError(
                f"a {self.kind} update carries exactly {list(expected)}, got {names}"
            )
        return self

    def signed_body(self) -> dict[str, Any]:
        """Every field except the signature, as plain JSON types."""
        body = self.model_dump(mode="json")
        body.pop("signature")
        return body

    def file(self, name: str) -> UpdateFile:
        for f in self.files:
            if f.name == name:
                return f
        raise KeyError(f"update has no file {name!r}; it has {[f.name for f in self.files]}")


def canonical_bytes(body: dict[str, Any]) -> bytes:
    """The exact bytes that are signed: sorted keys, no spaces, ASCII only."""
    return json.dumps(body, sort_keys=True, separators=(",", ":"), ensure_ascii=True).encode()


class UpdateLimits(Frozen):
    """What the onboard watcher accepts, and how patiently it waits.

    Attributes:
        poll_interval_s: [s] Least time between two scans of the exchange directory.
        full_scan_interval_s: [s] With change notification (inotify), an idle, empty exchange
            directory is still scanned this often: network and FUSE mounts deliver no events
            for changes made on the other side.
        event_watch: Use change notification where the platform has it.
        settle_s: [s] An entry that has not changed for this long and still is not a complete,
            readable update is refused (a half-copied one is waited for until then).
        incomplete_timeout_s: [s] A signed update whose files are still incomplete after this
            long is refused.
        max_manifest_bytes: [byte] Largest ``update.json`` read.
        max_file_bytes: [byte] Largest single file of an update.
        max_update_bytes: [byte] Largest sum of the files of one update.
        max_archive_entries: Most entries in a zip archive of an update (``policy.npz``).
        max_archive_bytes: [byte] Largest DECOMPRESSED size of such an archive (all entries),
            checked against its headers and again while decompressing (a zip bomb is refused).
        max_entries: Entries in the exchange directory looked at per scan; beyond it the rest
            is refused as a flood (oldest first are kept).
        max_moves_per_scan: Entries moved to ``rejected/`` per scan (bounds the time one scan
            can take under a flood; the rest wait for the next scan).
        max_events_per_scan: Acknowledgement events per scan; further rejections of the same
            scan are summed into one ``update_flood`` event.
        health_cycles: Cycles after a swap that must run healthy before it is confirmed.
        max_trial_restarts: Restarts tolerated while a swap is on trial; one more rolls back.
        dry_run_records: Recent telemetry records kept for the dry run of a new policy or
            translator.
        dry_run_samples: Extra observations sampled in [-1, 1] (normalised) for the dry run.
        hook_timeout_s: [s] Wall-time limit of a script hook's child process.
        hook_output_bytes: [byte] Output of a hook kept for the downlink (head of each stream).
    """

    poll_interval_s: float = Field(default=1.0, ge=0)
    full_scan_interval_s: float = Field(default=30.0, ge=0)
    event_watch: bool = True
    settle_s: float = Field(default=30.0, ge=0)
    incomplete_timeout_s: float = Field(default=3600.0, ge=0)
    max_manifest_bytes: int = Field(default=64 * 1024, gt=0)
    max_file_bytes: int = Field(default=16 * 1024 * 1024, gt=0)
    max_update_bytes: int = Field(default=32 * 1024 * 1024, gt=0)
    max_archive_entries: int = Field(default=64, gt=0)
    max_archive_bytes: int = Field(default=16 * 1024 * 1024, gt=0)
    max_entries: int = Field(default=32, gt=0)
    max_moves_per_scan: int = Field(default=64, gt=0)
    max_events_per_scan: int = Field(default=8, gt=0)
    health_cycles: int = Field(default=10, ge=1)
    max_trial_restarts: int = Field(default=1, ge=0)
    dry_run_records: int = Field(default=32, ge=1)
    dry_run_samples: int = Field(default=256, ge=0)
    hook_timeout_s: float = Field(default=10.0, gt=0)
    hook_output_bytes: int = Field(default=2048, gt=0)


class RuntimeConfigUpdate(Frozen):
    """The content of a ``config`` update (``runtime_config.json``); absent keys stay as they are.

    Attributes:
        authority: New authority settings (as ``authority.json``); every action named must be
            in the bundle's action spec.
        downlink: New downlink settings (as ``downlink.json``: tiers, budget, packet size,
            health line cadence).
        updates: New watcher limits (a full :class:`UpdateLimits`).

    There is no cycle period: the serve loop is paced by the telemetry it receives.
    """

    authority: AuthoritySettings | None = None
    downlink: DownlinkConfig | None = None
    updates: UpdateLimits | None = None


#: Optional bundle file with the bundle's update settings (:class:`BundleUpdateSettings`).
UPDATES_FILE = "updates.json"


class BundleUpdateSettings(Frozen):
    """What a bundle allows of drop-in updates (``updates.json`` in the bundle).

    Attributes:
        hooks_enabled: Script-hook updates may run (off unless the mission enables them).
        limits: The watcher's limits.
    """

    hooks_enabled: bool = False
    limits: UpdateLimits = UpdateLimits()
