"""The watcher's persistent state: active slots, last-known-good, trial, versions, history.

Layout of the state directory::

    state/state.json        # the one commit point (this module's StateFile)
    state/state.prev.json   # the previous commit, used if state.json is unreadable
    state/slots/KIND-VERSION/   # a complete, fsync'd, verified copy of an update's files
    state/staging/          # copies being verified (never referenced by state.json)

A swap is: finish the slot (files written and fsync'd, then the directory renamed into
``slots/``), then replace ``state.json`` in one ``os.replace``. A crash before that rename of
``state.json`` restarts on the old version; a crash after it restarts on the new one. The
slot that ``state.json`` names is always complete, and every slot's files are checked against
its own signed manifest again when they are loaded, so a restart is never a mix.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import secrets
import shutil
import stat
from collections.abc import Iterator
from pathlib import Path

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from schemas.errors import UpdateError
from schemas.update import MANIFEST_NAME, UpdateManifest

STATE_FILE = "state.json"
PREV_FILE = "state.prev.json"
SLOTS_DIR = "slots"
STAGING_DIR = "staging"
HISTORY_LEN = 64
#: Approval files remembered by their id (a replayed file is refused by it).
APPROVAL_FILES_LEN = 64


class CommitError(UpdateError):
    """``state.json`` could not be written; the outcome was not committed."""


def _identity(path: Path) -> tuple[int, int, bool]:
    """Device, inode and is-a-link of ``path`` itself (links not followed)."""
    try:
        st = os.lstat(path)
    except OSError:
        return (-1, -1, False)
    return (st.st_dev, st.st_ino, stat.S_ISLNK(st.st_mode))


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid")


class SlotRef(_Model):
    """An installed update: its kind, version, slot directory and exchange entry name."""

    kind: str
    version: int
    slot: str
    entry: str = ""


class Trial(_Model):
    """A swap under health check.

    Attributes:
        kind: The kind swapped.
        version: The version on trial.
        healthy_cycles: Healthy cycles counted so far.
        restarts: Restarts of the serve process since the swap.
    """

    kind: str
    version: int
    healthy_cycles: int = 0
    restarts: int = 0


class HistoryItem(_Model):
    kind: str
    version: int
    entry: str
    status: str
    reason: str = ""


class SeenApprovalFile(_Model):
    """An approval file decided before: its id (head of its signature), entry and outcome."""

    file_id: str
    entry: str
    status: str


class Ack(_Model):
    """An acknowledgement decided in a commit and not yet sent (exactly-once delivery).

    It is written in the same ``state.json`` commit as the outcome it reports, then the
    entry is moved and the event sent, then it is removed in the next commit. A restart in
    between finishes it (:meth:`flight_bundle.updates.watcher.UpdateWatcher.restore`), so the
    ground hears the true outcome once, never a "replay" of a committed update.

    Attributes:
        event: The event kind (``update_accepted``, ``update_rejected``).
        entry: The entry's name in the exchange directory.
        folder: Where the entry goes (``archive`` or ``rejected``).
        dest: Its name there, chosen before the commit.
        note: The text of its ``.reason`` file.
        detail: The event's detail (``moved_to`` is added when it is sent).
        id: Random 64-bit id, committed with the outcome and sent in the event's detail as
            ``ack``: a kill after the sink took the event and before the next commit sends it
            again after the restart with the same id, and the ground keeps the first.
    """

    event: str
    entry: str
    folder: str
    dest: str
    note: str = ""
    detail: dict[str, str | int | float | bool | None] = {}
    id: str = Field(default_factory=lambda: secrets.token_hex(8))


class StateFile(_Model):
    """What ``state.json`` holds.

    Attributes:
        format: Layout version of this file.
        active: Kind -> installed update; a kind absent here runs the bundle's own files.
        lkg: Kind -> the last-known-good before the current one (None: the bundle's own).
        trial: The swap under health check, if any.
        versions: Kind -> highest version consumed (accepted, refused after its signature
            verified, or rolled back); a version at or below it is never applied again.
        history: The last few outcomes, newest last.
        pending: Acknowledgements committed but not yet sent (:class:`Ack`).
        approval_files: The last approval files decided (a replayed one is refused).
        approval_ids: The ids of the last approvals received, accepted or refused (a
            replayed approval is refused as a duplicate, also after a restart).
    """

    format: int = 1
    active: dict[str, SlotRef] = {}
    lkg: dict[str, SlotRef | None] = {}
    trial: Trial | None = None
    versions: dict[str, int] = {}
    history: list[HistoryItem] = Field(default_factory=list)
    pending: list[Ack] = Field(default_factory=list)
    approval_files: list[SeenApprovalFile] = Field(default_factory=list)
    approval_ids: list[str] = Field(default_factory=list)

    def approval_outcome(self, file_id: str) -> tuple[str, str] | None:
        """(entry, status) of the approval file ``file_id`` if it was decided before."""
        for item in self.approval_files:
            if item.file_id == file_id:
                return item.entry, item.status
        return None

    def note_approvals(self, file_id: str, entry: str, status: str, ids: list[str],
                       max_seen: int) -> None:
        """Remember an approval file and its approvals' ids (the newest ``max_seen`` ids)."""
        self.approval_files.append(SeenApprovalFile(file_id=file_id, entry=entry[:80],
                                                    status=status))
        del self.approval_files[:-APPROVAL_FILES_LEN]
        self.approval_ids.extend(ids)
        del self.approval_ids[:-max_seen]

    def restore(self, snapshot: StateFile) -> None:
        """Put every field back as ``snapshot`` has it (in place: the state object is shared)."""
        for name in type(self).model_fields:
            setattr(self, name, getattr(snapshot, name))

    def last_version(self, kind: str) -> int:
        return self.versions.get(kind, 0)

    def outcome(self, kind: str, version: int, entry: str) -> str | None:
        """``accepted`` or ``rejected`` when this entry's version was decided (and so
        acknowledged) before, as far as the history reaches; else None."""
        for item in self.history:
            if (item.kind, item.version, item.entry) == (kind, version, entry[:80]) and \
                    item.status in ("accepted", "rejected"):
                return item.status
        return None

    def note(self, kind: str, version: int, entry: str, status: str, reason: str = "") -> None:
        self.versions[kind] = max(self.versions.get(kind, 0), version)
        self.history.append(HistoryItem(kind=kind, version=version, entry=entry[:80],
                                        status=status, reason=reason[:300]))
        del self.history[:-HISTORY_LEN]


class StateStore:
    """Reads and commits :class:`StateFile` atomically; owns the slot directories.

    The state directory and its ``slots/`` and ``staging/`` are opened once, at start-up, as
    directory descriptors (the folders below the state directory with ``O_NOFOLLOW``), and
    every read, write, rename and removal goes relative to them: a folder replaced by a link
    or another directory while the loop runs is never written through, not even between
    :meth:`check` and the use. :meth:`check` still says so, so the watcher reports it.

    Args:
        root: The state directory (created if missing).
    """

    def __init__(self, root: Path):
        self.root = Path(root)
        self.slots = self.root / SLOTS_DIR
        self.staging = self.root / STAGING_DIR
        self.root.mkdir(parents=True, exist_ok=True)
        self._fds: dict[str, int] = {}
        self._fds["root"] = os.open(self.root, _DIR_FLAGS & ~os.O_NOFOLLOW)  # as configured
        for key, name in (("slots", SLOTS_DIR), ("staging", STAGING_DIR)):
            with contextlib.suppress(FileExistsError):
                os.mkdir(name, dir_fd=self._fds["root"])
            try:
                self._fds[key] = os.open(name, _DIR_FLAGS, dir_fd=self._fds["root"])
            except OSError as exc:
                self.close()
                raise UpdateError(f"{self.root / name}: not a real directory of the update state "
                                  f"({exc.strerror or exc}); the watcher will not use it (hint: "
                                  "remove it on the ground side)") from exc
        self.recovered_from: str | None = None
        self._identity = {p: _identity(p) for p in (self.root, self.slots, self.staging)}

    def staging_via(self) -> Path:
        """The staging folder as its descriptor's path (``/proc/self/fd/N``: the folder opened
        at start-up, whatever its name points to now); its name where there is no ``/proc``."""
        proc = Path(f"/proc/self/fd/{self._fds['staging']}")
        return proc if proc.is_dir() else self.staging

    def close(self) -> None:
        """Close the directory descriptors (the store is unusable after)."""
        for key in list(self._fds):
            with contextlib.suppress(OSError):
                os.close(self._fds.pop(key))

    def __del__(self) -> None:
        self.close()

    def check(self) -> None:
        """Refuse to go on if the state directory or its folders were replaced (by a link or
        another directory) since start-up; called before every use. (The uses go through the
        descriptors opened at start-up in any case.)

        Raises:
            UpdateError: naming the folder and what it is now.
        """
        for path, ident in self._identity.items():
            now = _identity(path)
            if now != ident:
                raise UpdateError(
                    f"{path}: the update state folder was replaced since start-up (now "
                    f"{'a symbolic link' if now[2] else 'another directory'}); nothing is "
                    "read or written through it (hint: restore it on the ground side and "
                    "restart)"
                )

    def load(self) -> StateFile:
        """The committed state; falls back to the previous commit if the current is damaged.

        Raises:
            UpdateError: both copies exist and are damaged (the versions would be lost).
        """
        self.check()
        problems = []
        root = self._fds["root"]
        for name in (STATE_FILE, PREV_FILE):
            path = self.root / name
            try:
                raw = _read_at(root, name)
            except FileNotFoundError:
                continue
            try:
                state = StateFile.model_validate(json.loads(raw.decode("utf-8")))
            except (OSError, ValueError, ValidationError) as exc:
                problems.append(f"{path}: {str(exc)[:200]}")
                continue
            if name == PREV_FILE and _exists_at(root, STATE_FILE):
                self.recovered_from = PREV_FILE
            return state
        if problems:
            raise UpdateError(
                "update state unreadable: " + "; ".join(problems) + "; hint: the version "
                "history is lost, so remove the state directory only after checking the ground "
                "will not replay old updates"
            )
        return StateFile()

    @contextlib.contextmanager
    def transaction(self, state: StateFile) -> Iterator[None]:
        """Changes to ``state`` and their :meth:`commit` inside the block happen together or
        not at all: if the state directory fails (full, read-only), ``state`` is put back.

        Raises:
            CommitError: the commit failed; nothing changed, on disk or in memory.
        """
        snapshot = state.model_copy(deep=True)
        try:
            yield
        except OSError as exc:
            state.restore(snapshot)
            raise CommitError(
                f"{self.root}: cannot commit the update state ({exc.strerror or exc}); nothing "
                "changed (hint: free space there or make it writable)"
            ) from exc

    def commit(self, state: StateFile) -> None:
        """Write ``state.json`` so that a crash at any point leaves one complete commit."""
        self.check()
        data = json.dumps(state.model_dump(mode="json"), indent=2).encode()
        root = self._fds["root"]
        try:
            previous = _read_at(root, STATE_FILE)
        except FileNotFoundError:
            previous = None
        if previous is not None:
            replace_at(root, PREV_FILE, previous)
        replace_at(root, STATE_FILE, data)

    # -- slots ------------------------------------------------------------------------------

    def install_slot(self, staged: Path, manifest: UpdateManifest) -> SlotRef:
        """Move a verified staging directory into ``slots/`` (atomic rename, fsync'd)."""
        self.check()
        name = f"{manifest.kind}-{manifest.version}"
        slots = self._fds["slots"]
        if _exists_at(slots, name):
            _remove_at(slots, name)
        os.rename(Path(staged).name, name, src_dir_fd=self._fds["staging"], dst_dir_fd=slots)
        os.fsync(slots)
        return SlotRef(kind=manifest.kind, version=manifest.version, slot=name)

    def read_slot(self, ref: SlotRef) -> tuple[UpdateManifest, dict[str, bytes]]:
        """The files of an installed slot, each checked against the slot's manifest.

        Raises:
            UpdateError: the slot is missing, incomplete, or a file does not match.
        """
        self.check()
        base = self.slots / ref.slot
        try:
            if not _plain(ref.slot):
                raise ValueError(f"slot name {ref.slot!r} is not a plain name")
            fd = os.open(ref.slot, _DIR_FLAGS, dir_fd=self._fds["slots"])
            try:
                manifest = UpdateManifest.model_validate(
                    json.loads(_read_at(fd, MANIFEST_NAME).decode("utf-8")))
                bad = [f.name for f in manifest.files if not _plain(f.name)]
                if bad:
                    raise ValueError(f"file names {bad[:3]} are not plain names")
                files = {f.name: _read_at(fd, f.name) for f in manifest.files}
            finally:
                os.close(fd)
        except (OSError, ValueError, ValidationError) as exc:
            raise UpdateError(f"{base}: slot unreadable ({str(exc)[:200]})") from exc
        for f in manifest.files:
            data = files[f.name]
            if len(data) != f.size or hashlib.sha256(data).hexdigest() != f.sha256:
                raise UpdateError(f"{base}/{f.name}: does not match its manifest (damaged slot)")
        if manifest.kind != ref.kind or manifest.version != ref.version:
            raise UpdateError(f"{base}: holds {manifest.kind} v{manifest.version}, state.json "
                              f"says {ref.kind} v{ref.version}")
        return manifest, files

    def collect(self, state: StateFile) -> None:
        """Remove slots and staging copies no commit refers to (left by a crash)."""
        self.check()
        keep = {r.slot for r in state.active.values()}
        keep |= {r.slot for r in state.lkg.values() if r is not None}
        for key, spare in (("slots", keep), ("staging", set())):
            fd = self._fds[key]
            for name in os.listdir(fd):
                if name not in spare:
                    with contextlib.suppress(OSError):
                        _remove_at(fd, name)


#: Flags of a directory opened for the ``*_at`` calls: never a link.
_DIR_FLAGS = os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW | getattr(os, "O_CLOEXEC", 0)


def _plain(name: str) -> bool:
    return bool(name) and name not in (".", "..") and "/" not in name and "\0" not in name


def _read_at(dir_fd: int, name: str) -> bytes:
    """The bytes of the regular file ``name`` in the directory ``dir_fd`` (a link is refused)."""
    fd = os.open(name, os.O_RDONLY | os.O_NOFOLLOW | getattr(os, "O_CLOEXEC", 0), dir_fd=dir_fd)
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise OSError(f"{name}: not a regular file")
        chunks = []
        while chunk := os.read(fd, 1 << 20):
            chunks.append(chunk)
        return b"".join(chunks)
    finally:
        os.close(fd)


def _exists_at(dir_fd: int, name: str) -> bool:
    try:
        os.lstat(name, dir_fd=dir_fd)
    except FileNotFoundError:
        return False
    return True


def replace_at(dir_fd: int, name: str, data: bytes) -> None:
    """Replace ``name`` in ``dir_fd`` with ``data`` (fsync'd, then one rename, then the
    directory fsync'd): a crash leaves the old or the new."""
    tmp = name + ".tmp"
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_NOFOLLOW
                 | getattr(os, "O_CLOEXEC", 0), 0o644, dir_fd=dir_fd)
    try:
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view):]
        os.fsync(fd)
    finally:
        os.close(fd)
    os.replace(tmp, name, src_dir_fd=dir_fd, dst_dir_fd=dir_fd)
    os.fsync(dir_fd)


def _remove_at(dir_fd: int, name: str) -> None:
    """Remove ``name`` from ``dir_fd``: a directory tree (never following a link), else the entry."""
    st = os.lstat(name, dir_fd=dir_fd)
    if stat.S_ISDIR(st.st_mode):
        shutil.rmtree(name, dir_fd=dir_fd)
    else:
        os.unlink(name, dir_fd=dir_fd)
