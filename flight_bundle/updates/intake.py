"""Intake of drop-in updates: find complete, signed, fresh updates in the exchange directory.

The exchange directory is a mount the ground writes to, possibly a network or FUSE file system
with no change notification, so it is **polled** (``os.scandir`` plus ``lstat``; the cost of a
scan is printed by ``benchmarks/updates.py``); where inotify works, the watcher skips the scans
of an idle, empty directory (:mod:`flight_bundle.updates.dirwatch`). Each scan looks at every
entry and gives it one verdict:

* **wait**: not complete yet (no ``update.json``, a listed file missing or shorter than the
  manifest says). Half-copied files are never read as content.
  An entry that stops changing and is still not an update is refused after
  ``limits.settle_s``; a *signed* manifest whose files stay incomplete gets
  ``limits.incomplete_timeout_s`` (an upload may resume on the next ground pass).
* **reject** (moved to ``rejected/`` with a ``.reason`` file beside it): a symbolic link
  (never followed), a hard link, a plain file at the top, a device or pipe, a file larger than
  the limits, names that are not plain, an unsigned or forged manifest, another mission or
  bundle, a hook when hooks are disabled, a version not above the last one of its kind (an
  ``approval`` file: signed by no operator's key, or processed before), files
  not listed in the manifest, more entries than ``limits.max_entries`` (a flood), and a file
  of the signed size whose sha256 is not the signed one (altered after signing: refused at
  once, since an upload writes the manifest last). An entry that cannot be judged at all is
  refused with the exception named; one entry never stops the scan of the others.
* **ready**: every file's size and sha256 match the signed manifest. The files are copied
  (opened with ``O_NOFOLLOW``) into the state directory's staging area and hashed again from the
  copy, so what is validated and installed is exactly what was signed, whatever happens to the
  exchange directory afterwards.

``archive/`` and ``rejected/`` are checked at every scan (one replaced by a link is renamed
aside, never followed) and every move opens them relative to the exchange directory with
``O_NOFOLLOW`` (:mod:`flight_bundle.updates.folders`), so no entry is ever moved out of the
exchange directory. A copy of an update already decided and acknowledged under the same name
(its move failed before) is moved without a second outcome (``leftover``).

The caller (:mod:`flight_bundle.updates.watcher`) validates a ready update, installs it or
rejects it, and then moves it (:meth:`Intake.move`, to the name :meth:`Intake.plan` chose before
its commit): nothing is deleted, and nothing is processed twice.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import stat
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from pydantic import ValidationError

from flight_bundle.updates import folders
from flight_bundle.updates.files import (
    ensure_real_dir,
    fsync_dir,
    hash_nofollow,
    read_nofollow,
    write_durable,
)
from flight_bundle.updates.signature import PublicKey, verify_manifest
from schemas.errors import UpdateError
from schemas.update import MANIFEST_NAME, UpdateLimits, UpdateManifest, safe_name

ARCHIVE_DIR = "archive"
REJECTED_DIR = "rejected"
#: Default state directory, inside the exchange directory (override with FLIGHT_BUNDLE_STATE).
STATE_DIR = ".state"
RESERVED = frozenset({ARCHIVE_DIR, REJECTED_DIR, STATE_DIR})
#: Most directory entries inside one update (its files, the manifest, a copier's temp files).
MAX_CHILDREN = 24


def _write_plain(path: Path, data: bytes) -> None:
    with open(path, "wb") as fh:
        fh.write(data)


def approval_file_id(manifest: UpdateManifest) -> str:
    """An approval file's identity: the head of its Ed25519 signature (which covers every
    field and file hash), remembered in the state directory against replay."""
    return manifest.signature[:32]


@dataclass(frozen=True)
class Ready:
    """A complete, signed, fresh update whose files were copied and re-hashed.

    Attributes:
        entry: Its name in the exchange directory.
        manifest: The verified manifest.
        staged: Directory holding the verified copies of its files (by name: the state store
            moves it through its own descriptors).
        files: The verified bytes of its files (validation reads these, never the copies'
            path again).
    """

    entry: str
    manifest: UpdateManifest
    staged: Path
    files: dict[str, bytes] = field(default_factory=dict, repr=False)


@dataclass(frozen=True)
class Rejected:
    """An entry refused by the intake, already moved to ``rejected/``.

    Attributes:
        entry: Its name in the exchange directory (as received, possibly hostile).
        reason: Why, in the project's message form.
        manifest: The manifest when one could be read and checked, else None.
        moved_to: Where it now is, or None when it could not be moved.
    """

    entry: str
    reason: str
    manifest: UpdateManifest | None = None
    moved_to: str | None = None


@dataclass
class _Track:
    fingerprint: tuple
    last_change: float


@dataclass
class _Verdict:
    kind: str  # "wait" | "reject" | "ready" | "leftover"
    reason: str = ""
    manifest: UpdateManifest | None = None
    signed_wait: bool = False
    folder: str = ""  # where a leftover goes


@dataclass
class Intake:
    """Scans the exchange directory; see the module docstring for the verdicts.

    Args:
        exchange: The exchange directory the ground drops updates into.
        staging: Where verified copies are placed (inside the state directory).
        limits: Sizes, counts and patience.
        mission: This bundle's mission name.
        bundle_id: This bundle's identity (:func:`flight_bundle.updates.signature.bundle_id`).
        key: The ground public key, or None (then every update is refused as unverifiable).
        hooks_enabled: Whether script hooks may be accepted.
        last_version: Kind -> highest version consumed so far (persisted by the caller).
        outcome_of: ``(kind, version, entry)`` -> ``accepted``/``rejected`` when that very
            entry was decided and acknowledged before (a copy left behind is then moved
            without a second acknowledgement), else None.
        clock: Monotonic clock [s] (injectable for tests).
        approval_key: Key id -> the operator's public key that signs approvals, or None.
        approval_outcome: An approval file's id (:func:`approval_file_id`) -> the entry it
            came as and its outcome, when it was decided before (a replay or a leftover).
    """

    exchange: Path
    staging: Path
    limits: UpdateLimits
    mission: str
    bundle_id: str
    key: PublicKey | None
    hooks_enabled: bool
    last_version: Callable[[str], int]
    outcome_of: Callable[[str, int, str], str | None] = lambda kind, version, entry: None
    clock: Callable[[], float] = time.monotonic
    #: key_id -> the operator's key that signs approvals (None: no operator holds it).
    approval_key: Callable[[str], PublicKey | None] = lambda key_id: None
    #: approval file id -> (entry, ``accepted``/``rejected``) when it was decided before.
    approval_outcome: Callable[[str], tuple[str, str] | None] = lambda file_id: None
    _tracks: dict[str, _Track] = field(default_factory=dict)
    _hashes: dict[tuple, str] = field(default_factory=dict)
    _stuck: set[str] = field(default_factory=set)
    _moves: int = 0
    #: Entries about to be moved by a committed acknowledgement (left alone by the scan).
    pending: set[str] = field(default_factory=set)
    #: Reserved folders found replaced by the last scan (:meth:`_check_reserved`).
    displaced: list[str] = field(default_factory=list)
    #: Copies of updates decided and acknowledged before, moved by the last scan.
    leftovers: list[Rejected] = field(default_factory=list)
    _start_up: list[str] = field(default_factory=list)
    #: Why moves were refused since the caller last emptied it.
    move_errors: list[str] = field(default_factory=list)
    #: Entries (other than the reserved folders) the last scan found; 0 means nothing to wait on.
    entries_seen: int = 0
    #: Where the copies are written: the staging folder through the state store's descriptor
    #: (None: by the ``staging`` path).
    staging_via: Callable[[], Path] | None = None

    def __post_init__(self) -> None:
        self.exchange = Path(self.exchange)
        self.staging = Path(self.staging)
        with os.scandir(self.exchange) as it:  # a folder replaced while down: set aside now
            self._start_up = self._check_reserved({e.name: e for e in it if e.name in RESERVED})
        for sub in (ARCHIVE_DIR, REJECTED_DIR):
            ensure_real_dir(self.exchange / sub)
        self.staging.mkdir(parents=True, exist_ok=True)

    # -- one scan -----------------------------------------------------------------------

    def scan(self, stage: bool = True) -> tuple[list[Rejected], Ready | None]:
        """Look at every entry once; return the rejections made and at most one ready update.

        Rejected entries are moved at once (at most ``limits.max_moves_per_scan`` per scan);
        a ready update stays where it is until the caller archives or rejects it.

        Args:
            stage: Copy out a ready update; False while the caller is busy with another (the
                ready one is then left for a later scan).
        """
        self._moves = 0
        self.leftovers = []
        now = self.clock()
        try:
            with os.scandir(self.exchange) as it:
                entries = list(it)
        except OSError as exc:
            raise UpdateError(
                f"{self.exchange}: cannot list the exchange directory ({exc.strerror})"
            ) from exc
        names = [e.name for e in entries if e.name not in RESERVED]
        self.displaced = self._start_up + self._check_reserved(
            {e.name: e for e in entries if e.name in RESERVED}
        )
        self._start_up = []
        names = [n for n in names if n not in self._stuck and n not in self.pending]
        self.entries_seen = len(names)
        for gone in set(self._tracks) - set(names):
            del self._tracks[gone]
        names.sort(key=lambda n: (self._mtime(n), n))
        rejected: list[Rejected] = []
        limit = self.limits.max_entries
        if len(names) > limit:
            flood, names = names[limit:], names[:limit]
            for name in flood:
                if self._moves >= self.limits.max_moves_per_scan:
                    break
                rejected.append(self.reject(
                    name,
                    f"{self.exchange}: flood: {len(flood) + limit} entries at once, more than "
                    f"the {limit} looked at per scan; the newest are refused (hint: send fewer "
                    "updates per pass)",
                ))
        ready: Ready | None = None
        for name in names:
            if self._moves >= self.limits.max_moves_per_scan:
                break
            try:
                verdict = self._judge(name, now)
            except OSError as exc:  # vanished or unreadable mid-scan: look again next time
                if not (self.exchange / name).exists() and not os.path.islink(
                    self.exchange / name
                ):
                    continue
                verdict = _Verdict("wait", f"{name}: unreadable ({exc.strerror})")
            except Exception as exc:  # noqa: BLE001 - one entry never stops the scan
                verdict = _Verdict("reject", f"{name[:80]}: could not be judged "
                                             f"({type(exc).__name__}: {str(exc)[:200]}); refused")
            if verdict.kind == "wait":
                track = self._tracks.get(name)
                patience = (
                    self.limits.incomplete_timeout_s if verdict.signed_wait
                    else self.limits.settle_s
                )
                if track is not None and now - track.last_change >= patience:
                    rejected.append(self.reject(
                        name,
                        f"{name}: still not a complete update after {patience:g} s without "
                        f"change: {verdict.reason}",
                        verdict.manifest,
                    ))
                continue
            if verdict.kind == "reject":
                rejected.append(self.reject(name, verdict.reason, verdict.manifest))
                continue
            if verdict.kind == "leftover":  # already acknowledged: moved, not refused again
                moved = self._move(name, verdict.folder, verdict.reason)
                self._tracks.pop(name, None)
                self.leftovers.append(Rejected(name, verdict.reason, verdict.manifest, moved))
                continue
            # approvals do not wait for a trial or a running hook: they touch neither
            if (stage or (verdict.manifest is not None and verdict.manifest.kind == "approval")) \
                    and ready is None and verdict.manifest is not None:
                try:
                    ready = self._stage(name, verdict.manifest)
                except UpdateError as exc:
                    rejected.append(self.reject(name, str(exc), verdict.manifest))
                except OSError as exc:  # the state directory is full or read-only
                    rejected.append(self.reject(
                        name, f"{name}: cannot be copied to the state directory "
                              f"{self.staging} ({exc.strerror or exc}); refused, its version "
                              "is not consumed (hint: free space there, then send it again)",
                        verdict.manifest))
        return rejected, ready

    def _mtime(self, name: str) -> float:
        try:
            return os.lstat(self.exchange / name).st_mtime
        except OSError:
            return 0.0

    # -- the verdict on one entry ---------------------------------------------------------

    def _judge(self, name: str, now: float) -> _Verdict:  # noqa: C901 - one flat list of checks
        path = self.exchange / name
        st = os.lstat(path)
        if stat.S_ISLNK(st.st_mode):
            try:
                target = os.readlink(path)[:120]
            except OSError:
                target = "?"
            return _Verdict("reject", f"{name}: symbolic link to {target!r}: links are never "
                                      "followed out of (or within) the exchange directory")
        if stat.S_ISREG(st.st_mode):
            return _Verdict("reject", f"{name}: a plain file is not an update; an update is a "
                                      f"directory holding {MANIFEST_NAME} and its files")
        if not stat.S_ISDIR(st.st_mode):
            return _Verdict("reject", f"{name}: not a regular directory (device, pipe or "
                                      "socket); refused")
        children: dict[str, os.stat_result] = {}
        with os.scandir(path) as it:
            for entry in it:
                children[entry.name] = entry.stat(follow_symlinks=False)
                if len(children) > MAX_CHILDREN:
                    return _Verdict("reject", f"{name}: more than {MAX_CHILDREN} files in one "
                                              "update; refused")
        fingerprint = (st.st_mtime_ns, tuple(sorted(
            (n, s.st_size, s.st_mtime_ns) for n, s in children.items()
        )))
        track = self._tracks.get(name)
        if track is None or track.fingerprint != fingerprint:
            self._tracks[name] = _Track(fingerprint, now)
        if not safe_name(name):
            return _Verdict("wait", f"entry name {name[:80]!r} is not a plain name (letters, "
                                    "digits, '._-', at most 64 characters)")
        for child, cst in children.items():
            if stat.S_ISLNK(cst.st_mode):
                return _Verdict("reject", f"{name}/{child[:80]}: symbolic link: links are never "
                                          "followed; refused")
            if not stat.S_ISREG(cst.st_mode):
                return _Verdict("reject", f"{name}/{child[:80]}: not a regular file (a "
                                          "directory, device or pipe); refused")
            if cst.st_nlink > 1:
                return _Verdict("reject", f"{name}/{child[:80]}: hard link ({cst.st_nlink} names "
                                          "for one file, possibly outside the exchange "
                                          "directory); refused")
            if cst.st_size > self.limits.max_file_bytes:
                return _Verdict("reject", f"{name}/{child[:80]}: {cst.st_size} bytes, larger "
                                          f"than the {self.limits.max_file_bytes}-byte limit; "
                                          "refused")
        if MANIFEST_NAME not in children:
            return _Verdict("wait", f"no {MANIFEST_NAME} yet")
        if children[MANIFEST_NAME].st_size > self.limits.max_manifest_bytes:
            return _Verdict("reject", f"{name}/{MANIFEST_NAME}: "
                                      f"{children[MANIFEST_NAME].st_size} bytes, larger than "
                                      f"{self.limits.max_manifest_bytes}; refused")
        raw = read_nofollow(path / MANIFEST_NAME, self.limits.max_manifest_bytes)
        try:
            data = json.loads(raw)
        except RecursionError:
            return _Verdict("wait", f"{MANIFEST_NAME} is nested too deeply to be a manifest")
        except (ValueError, UnicodeDecodeError) as exc:
            return _Verdict("wait", f"{MANIFEST_NAME} is not (yet) valid JSON ({exc})")
        try:
            manifest = UpdateManifest.model_validate(data)
        except ValidationError as exc:
            errs = "; ".join(
                f"{'.'.join(str(p) for p in e['loc']) or 'manifest'}: {e['msg']}"
                for e in exc.errors()[:4]
            )
            return _Verdict("reject", f"{name}/{MANIFEST_NAME}: invalid manifest: {errs}")
        where = f"{name}/{MANIFEST_NAME}"
        if manifest.mission != self.mission:
            return _Verdict("reject", f"{where}: mission: this bundle flies {self.mission!r}, "
                                      f"the update is for {manifest.mission!r}; refused",
                            manifest)
        if manifest.bundle_id != self.bundle_id[: len(manifest.bundle_id)]:
            return _Verdict("reject", f"{where}: bundle_id: built for bundle "
                                      f"{manifest.bundle_id[:16]}, this is {self.bundle_id[:16]}; "
                                      "hint: build it with --bundle pointing at the flying bundle",
                            manifest)
        if manifest.kind == "approval":
            verdict = self._approval_freshness(name, manifest, where)
            if verdict is not None:
                return verdict
        else:
            verdict = self._freshness(name, manifest, where)
            if verdict is not None:
                return verdict
        if manifest.kind == "hook" and not self.hooks_enabled:
            return _Verdict("reject", f"{where}: kind: script hooks are disabled in this bundle "
                                      "(bundle.hooks_enabled is false); refused", manifest)
        total = sum(f.size for f in manifest.files)
        if total > self.limits.max_update_bytes:
            return _Verdict("reject", f"{where}: files add up to {total} bytes, more than the "
                                      f"{self.limits.max_update_bytes}-byte limit; refused",
                            manifest)
        listed = {f.name for f in manifest.files}
        for f in manifest.files:
            cst = children.get(f.name)
            if cst is None:
                return _Verdict("wait", f"{f.name}: not there yet", manifest, signed_wait=True)
            if cst.st_size < f.size:
                return _Verdict("wait", f"{f.name}: {cst.st_size} of {f.size} bytes",
                                manifest, signed_wait=True)
            if cst.st_size > f.size:
                return _Verdict("reject", f"{name}/{f.name}: {cst.st_size} bytes, the signed "
                                          f"manifest says {f.size}; refused", manifest)
        extra = sorted(set(children) - listed - {MANIFEST_NAME})
        if extra:
            return _Verdict("wait", f"files not listed in the manifest: "
                                    f"{[e[:40] for e in extra[:4]]}", manifest)
        for f in manifest.files:
            cst = children[f.name]
            key = (name, f.name, cst.st_size, cst.st_mtime_ns, cst.st_ctime_ns, cst.st_ino)
            digest = self._hashes.get(key)
            if digest is None:
                digest = hash_nofollow(path / f.name, f.size)
                self._hashes[key] = digest
            if digest != f.sha256:
                return _Verdict("reject", f"{name}/{f.name}: altered after signing: all "
                                          f"{f.size} bytes are there but their sha256 "
                                          f"{digest[:16]}... is not the signed "
                                          f"{f.sha256[:16]}...; refused (hint: rebuild the "
                                          "update; an upload writes the manifest last)",
                                manifest)
        return _Verdict("ready", manifest=manifest)

    def _freshness(self, name: str, manifest: UpdateManifest, where: str) -> _Verdict | None:
        """Signed by the ground key and a version above the last of its kind (else a verdict)."""
        if self.key is None:
            return _Verdict("reject", f"{where}: this bundle carries no ground key, so no update "
                                      "can be verified; refused", manifest)
        try:
            verify_manifest(manifest, self.key, where)
        except UpdateError as exc:
            return _Verdict("reject", str(exc), manifest)
        last = self.last_version(manifest.kind)
        done = self.outcome_of(manifest.kind, manifest.version, name) \
            if manifest.version <= last else None
        if done is not None:
            return _Verdict("leftover", f"{where}: v{manifest.version} was {done} and "
                                        "acknowledged before; this copy stayed behind (its "
                                        "move failed or was interrupted)", manifest,
                            folder=ARCHIVE_DIR if done == "accepted" else REJECTED_DIR)
        if manifest.version <= last:
            return _Verdict("reject", f"{where}: version: {manifest.version} is not above the "
                                      f"last {manifest.kind} version {last} (a replay or a "
                                      "stale update); refused", manifest)
        return None

    def _approval_freshness(self, name: str, manifest: UpdateManifest,
                            where: str) -> _Verdict | None:
        """Signed by an operator's key and not processed before (else a verdict).

        Approvals carry no growing version (operators sign independently); a file is known by
        its signature (:func:`approval_file_id`), which the state directory remembers.
        """
        key = self.approval_key(manifest.key_id)
        if key is None:
            return _Verdict("reject", f"{where}: key_id: signed by key {manifest.key_id}, which is "
                                      "no operator's approval key in this bundle (approvals are "
                                      "signed by an operator listed in approvals.operators, "
                                      "never by the update key); refused", manifest)
        try:
            verify_manifest(manifest, key, where)
        except UpdateError as exc:
            return _Verdict("reject", str(exc), manifest)
        done = self.approval_outcome(approval_file_id(manifest))
        if done is None:
            return None
        entry, status = done
        if entry == name[:80]:
            return _Verdict("leftover", f"{where}: this approval file was {status} and "
                                        "acknowledged before; this copy stayed behind (its "
                                        "move failed or was interrupted)", manifest,
                            folder=ARCHIVE_DIR if status == "accepted" else REJECTED_DIR)
        return _Verdict("reject", f"{where}: this approval file was processed before (as "
                                  f"{entry!r}, {status}): a replay; refused", manifest)

    # -- staging, archive, reject -----------------------------------------------------------

    def _stage(self, name: str, manifest: UpdateManifest) -> Ready:
        # An approval file is read once, right away, and never installed: its copy need not
        # survive a crash (the entry is still in the exchange directory until its commit).
        durable = manifest.kind != "approval"
        write = write_durable if durable else _write_plain
        sub = f"{manifest.kind}-{manifest.version}"
        dest = (self.staging_via() if self.staging_via is not None else self.staging) / sub
        shutil.rmtree(dest, ignore_errors=True)
        dest.mkdir(parents=True)
        copied: dict[str, bytes] = {}
        for f in manifest.files:
            data = read_nofollow(self.exchange / name / f.name, f.size)
            digest = hashlib.sha256(data).hexdigest()
            if len(data) != f.size or digest != f.sha256:
                shutil.rmtree(dest, ignore_errors=True)
                raise UpdateError(
                    f"{name}/{f.name}: changed while being copied (sha256 {digest[:12]}..., "
                    f"signed {f.sha256[:12]}...); refused"
                )
            write(dest / f.name, data)
            copied[f.name] = data
        write(dest / MANIFEST_NAME, json.dumps(manifest.model_dump(mode="json"), indent=2).encode())
        if durable:
            fsync_dir(dest)
        return Ready(entry=name, manifest=manifest, staged=self.staging / sub, files=copied)

    def reject(self, entry: str, reason: str, manifest: UpdateManifest | None = None) -> Rejected:
        """Move an entry to ``rejected/`` with a ``.reason`` file and return the rejection."""
        moved = self._move(entry, REJECTED_DIR, reason)
        self._tracks.pop(entry, None)
        if moved is None:
            why = self.move_errors[-1] if self.move_errors else "unknown"
            reason = (f"{reason} (not moved to {REJECTED_DIR}/: {why}; it is ignored from now "
                      "on)")
        return Rejected(entry=entry, reason=reason, manifest=manifest, moved_to=moved)

    def plan(self, entry: str, folder: str) -> str:
        """A fresh name in ``folder`` for ``entry`` (:func:`folders.plan_name`)."""
        return folders.plan_name(self.exchange, entry, folder)

    def _move(self, entry: str, folder: str, note: str) -> str | None:
        return self.move(entry, folder, self.plan(entry, folder), note)

    def move(self, entry: str, folder: str, dest: str, note: str) -> str | None:
        """Move ``entry`` to ``folder/dest`` with its ``.reason`` (:func:`folders.move_into`:
        never through a link).

        Returns:
            ``folder/dest``, or None when the move was refused or failed (the entry is then
            ignored until it goes away; :attr:`move_errors` says why).
        """
        self._moves += 1
        try:
            return folders.move_into(self.exchange, entry, folder, dest, note)
        except folders.MoveRefused as exc:
            self._stuck.add(entry)
            self.move_errors.append(str(exc))
            return None

    def _check_reserved(self, found_in_scan: dict[str, os.DirEntry]) -> list[str]:
        """``archive/`` and ``rejected/`` made real again (:func:`folders.check_reserved`)."""
        return folders.check_reserved(self.exchange, found_in_scan, (ARCHIVE_DIR, REJECTED_DIR))
