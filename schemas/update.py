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

import hashlib
import json
import math
import re
from typing import Any, Literal

from pydantic import Field, field_validator, model_validator

from schemas.bundle import AuthoritySettings, DownlinkConfig
from schemas.specs import Authority, Frozen

#: Manifest file name inside an update directory.
MANIFEST_NAME = "update.json"

#: Manifest format understood by this runtime; a newer one is refused with a hint.
FORMAT_VERSION = 1

UpdateKind = Literal["policy", "translator", "config", "hook", "approval"]
UPDATE_KINDS: tuple[str, ...] = ("policy", "translator", "config", "hook", "approval")

#: Plain names only: no separators, no leading dot, no "..", at most 64 characters.
SAFE_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")

#: The files each kind must carry (exact names); extra files are refused.
KIND_FILES: dict[str, tuple[str, ...]] = {
    "policy": ("policy.npz", "policy.json"),
    "translator": ("translator.json",),
    "config": ("runtime_config.json",),
    "hook": ("hook.py",),
    "approval": ("approvals.json",),
}

#: An operator's name: a plain identifier (it travels in every approved command's event).
OPERATOR_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,31}$")

#: The hard ceiling on approvals in one file, whatever a bundle's settings say.
MAX_APPROVALS_PER_FILE = 1024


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
        kind: ``policy``, ``translator``, ``config`` (runtime config), ``hook`` (script) or
            ``approval`` (operators' approvals of pending recommendations).
        mission: Mission name the update is for; another mission's update is refused.
        bundle_id: Identity of the target bundle (:func:`flight_bundle.updates.signature.bundle_id`).
        version: Must be greater than every version of this kind seen before (not for
            ``approval``: approvals are not a versioned configuration; their ids, kept in the
            state directory, and their expiry protect them from replay).
        created_utc: ISO-8601 time the ground built it (informational).
        description: One line for the operators.
        files: The files, each with size and sha256.
        key_id: Which key signed it (first 16 hex digits of sha256 of the public key): the
            ground's update key, or for ``approval`` the approving operator's key.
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


class ActionPhase(Frozen):
    """Where one action stands in the trust process, and what it was promoted (or demoted) on.

    Phase ``recommend`` is the paper's phase 5 (a human approves each action), ``autonomous``
    its phase 6 (the action type is pre-approved). It travels in the authority update so that
    an audit can replay the decision: ``evidence`` is the sha256 of the ledger rows the
    decision was taken on (the ground's ledger says how they are hashed).

    Attributes:
        phase: ``recommend`` or ``autonomous``; must be the authority the same update gives.
        evidence: sha256 (64 lower-case hex digits) of the evidence, or None (e.g. a demotion
            by hand, the bundle's initial state).
        decided_utc: ISO-8601 time the ground decided (informational).
        note: One line (who decided, the criterion that demoted it ...).
    """

    phase: Authority
    evidence: str | None = Field(default=None, pattern=r"^[0-9a-f]{64}$")
    decided_utc: str = Field(default="", max_length=40)
    note: str = Field(default="", max_length=200)

    @property
    def number(self) -> int:
        """The paper's phase number: 5 (recommend) or 6 (autonomous)."""
        return PHASE_NUMBER[self.phase]


#: The paper's deployment phase of each authority level.
PHASE_NUMBER: dict[str, int] = {"recommend": 5, "autonomous": 6}


class OperatorKey(Frozen):
    """One operator's Ed25519 public key, which approvals by that operator must be signed with.

    Attributes:
        public_key: The raw 32-byte key as 64 lower-case hex digits.
    """

    public_key: str = Field(pattern=r"^[0-9a-f]{64}$")

    @property
    def key_id(self) -> str:
        """First 16 hex digits of sha256 of the raw key (as ``UpdateManifest.key_id``)."""
        return hashlib.sha256(bytes.fromhex(self.public_key)).hexdigest()[:16]


class ApprovalSettings(Frozen):
    """Who may approve recommendations, and the bounds of the approval path onboard.

    Attributes:
        operators: Operator name -> public key. An approval file is signed by one operator's
            key and every approval in it names that operator. The mission's update key never
            signs approvals (see docs/bundle-and-updates.md, "Key custody").
        max_per_file: Most approvals in one file; a file with more is refused whole.
        max_pending: Recent ``recommend`` decisions the runtime remembers (cycle -> time,
            action); an approval of an older one is refused as unknown.
        max_seen: Approval ids remembered in the state directory (``state.json``, rewritten at
            every commit: keep it modest), so that a replayed approval is refused as a
            duplicate, also after a restart.
        max_lifetime_s: [s] Longest span from a decision's time to its approval's expiry.
        time_tolerance_s: [s] How far an approval's decision time may be from the decision's
            (the downlink sends ``time_s`` in steps of 1 ms).
    """

    operators: dict[str, OperatorKey] = {}
    max_per_file: int = Field(default=128, ge=1, le=MAX_APPROVALS_PER_FILE)
    max_pending: int = Field(default=1024, ge=1, le=65536)
    max_seen: int = Field(default=1024, ge=16, le=65536)
    max_lifetime_s: float = Field(default=86400.0, gt=0)
    time_tolerance_s: float = Field(default=0.001, ge=0)

    @model_validator(mode="after")
    def _operators(self) -> ApprovalSettings:
        for name in self.operators:
            if not OPERATOR_NAME.match(name):
                raise ValueError(f"operators: name {name!r} is not a plain name (letters, "
                                 "digits, '._-', at most 32 characters)")
        ids: dict[str, str] = {}
        for name, key in self.operators.items():
            if key.key_id in ids:
                raise ValueError(f"operators: {name!r} and {ids[key.key_id]!r} have the same "
                                 "key (every operator signs with a key of their own)")
            ids[key.key_id] = name
        return self

    def operator_of(self, key_id: str) -> str | None:
        """The operator whose key has ``key_id``, or None."""
        for name, key in self.operators.items():
            if key.key_id == key_id:
                return name
        return None


class Approval(Frozen):
    """An operator's approval of one pending recommendation.

    The bundle is named by the signed file that carries the approval (``UpdateManifest.
    bundle_id``, the sha256 of the bundle's ``manifest.json``). The decision is named by its
    ``cycle``, its ``time_s`` and its ``action`` exactly as the decision record had them.

    Attributes:
        id: A random identifier (16 to 32 lower-case hex digits), never reused: a second
            approval with the same id is refused as a duplicate.
        cycle: The decision's cycle.
        time_s: [s] The decision's mission time.
        action: The action approved (the decision's action).
        operator: Who approved; must be the operator whose key signed the file.
        expires_s: [s] Mission time after which the approval is void.
        note: One line from the operator.
    """

    id: str = Field(pattern=r"^[0-9a-f]{16,32}$")
    cycle: int = Field(ge=0, lt=2**63)
    time_s: float
    action: str = Field(min_length=1, max_length=64)
    operator: str
    expires_s: float
    note: str = Field(default="", max_length=200)

    @field_validator("operator")
    @classmethod
    def _name(cls, v: str) -> str:
        if not OPERATOR_NAME.match(v):
            raise ValueError(f"operator {v!r} is not a plain name (letters, digits, '._-', at "
                             "most 32 characters)")
        return v

    @model_validator(mode="after")
    def _times(self) -> Approval:
        if not (math.isfinite(self.time_s) and math.isfinite(self.expires_s)):
            raise ValueError(f"approval {self.id}: time_s and expires_s must be finite, got "
                             f"{self.time_s!r} and {self.expires_s!r}")
        if self.expires_s < self.time_s:
            raise ValueError(f"approval {self.id}: expires_s {self.expires_s:g} s is before the "
                             f"decision's time_s {self.time_s:g} s")
        return self


class ApprovalFile(Frozen):
    """The content of an ``approval`` update (``approvals.json``): a pass's worth of approvals.

    Attributes:
        approvals: One or more approvals, ids unique.
    """

    approvals: tuple[Approval, ...] = Field(min_length=1, max_length=MAX_APPROVALS_PER_FILE)

    @model_validator(mode="after")
    def _unique(self) -> ApprovalFile:
        ids = [a.id for a in self.approvals]
        if len(set(ids)) != len(ids):
            twice = sorted({i for i in ids if ids.count(i) > 1})
            raise ValueError(f"approvals: ids listed twice: {twice[:4]}")
        return self


class RuntimeConfigUpdate(Frozen):
    """The content of a ``config`` update (``runtime_config.json``); absent keys stay as they are.

    Attributes:
        authority: New authority settings (as ``authority.json``); every action named must be
            in the bundle's action spec.
        phases: Per action, its phase and the hash of the evidence it was promoted or demoted
            on (:class:`ActionPhase`); needs ``authority`` in the same update, and each phase
            must be the authority that update gives the action. The flying bundle's manifest
            is not changed.
        downlink: New downlink settings (as ``downlink.json``: tiers, budget, packet size,
            health line cadence).
        updates: New watcher limits (a full :class:`UpdateLimits`).
        approvals: New approval settings (a full :class:`ApprovalSettings`: operators and
            bounds), e.g. to add or revoke an operator's key.

    There is no cycle period: the serve loop is paced by the telemetry it receives.
    """

    authority: AuthoritySettings | None = None
    phases: dict[str, ActionPhase] | None = None
    downlink: DownlinkConfig | None = None
    updates: UpdateLimits | None = None
    approvals: ApprovalSettings | None = None

    @model_validator(mode="after")
    def _phases_match(self) -> RuntimeConfigUpdate:
        if self.phases is None:
            return self
        if self.authority is None:
            raise ValueError("phases: needs authority in the same update (the phase of an "
                             "action is its authority)")
        wrong = {a: (p.phase, self.authority.of(a)) for a, p in self.phases.items()
                 if p.phase != self.authority.of(a)}
        if wrong:
            action, (phase, level) = next(iter(sorted(wrong.items())))
            raise ValueError(f"phases.{action}.phase: {phase!r}, but authority gives {action!r} "
                             f"{level!r}; they must agree")
        return self


#: Optional bundle file with the bundle's update settings (:class:`BundleUpdateSettings`).
UPDATES_FILE = "updates.json"


class BundleUpdateSettings(Frozen):
    """What a bundle allows of drop-in updates (``updates.json`` in the bundle).

    Attributes:
        hooks_enabled: Script-hook updates may run (off unless the mission enables them).
        limits: The watcher's limits.
        approvals: Operators' keys and the bounds of the approval path.
    """

    hooks_enabled: bool = False
    limits: UpdateLimits = UpdateLimits()
    approvals: ApprovalSettings = ApprovalSettings()
