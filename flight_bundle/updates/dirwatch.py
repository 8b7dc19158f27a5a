"""Change notification for the exchange directory: Linux inotify through ctypes, else nothing.

The watcher still scans on a timer (network and FUSE mounts deliver no events for changes made
on the other side), but with a notifier it skips the scan of an idle, empty exchange directory
until something happens in it. No dependency: the kernel interface is three libc calls.
Symbolic links are never followed (``IN_DONT_FOLLOW``), and at most ``max_watches`` entries are
watched, so a flood of directories cannot exhaust the kernel's watch table.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import struct
from pathlib import Path

IN_MODIFY = 0x00000002
IN_ATTRIB = 0x00000004
IN_CLOSE_WRITE = 0x00000008
IN_MOVED_FROM = 0x00000040
IN_MOVED_TO = 0x00000080
IN_CREATE = 0x00000100
IN_DELETE = 0x00000200
IN_DELETE_SELF = 0x00000400
IN_MOVE_SELF = 0x00000800
IN_Q_OVERFLOW = 0x00004000
IN_ONLYDIR = 0x01000000
IN_DONT_FOLLOW = 0x02000000
IN_ISDIR = 0x40000000
MASK = (
    IN_MODIFY | IN_ATTRIB | IN_CLOSE_WRITE | IN_MOVED_FROM | IN_MOVED_TO | IN_CREATE
    | IN_DELETE | IN_DELETE_SELF | IN_MOVE_SELF
)
_EVENT = struct.Struct("iIII")


class Inotify:
    """Watches a directory and its immediate sub-directories (an update is one level deep).

    Raises:
        OSError: inotify is not available (not Linux, no libc, or the kernel refused).
    """

    def __init__(self, root: Path, max_watches: int = 64, skip: frozenset[str] = frozenset()):
        name = ctypes.util.find_library("c") or "libc.so.6"
        libc = ctypes.CDLL(name, use_errno=True)
        fd = libc.inotify_init1(os.O_NONBLOCK | os.O_CLOEXEC)
        if fd < 0:
            raise OSError(ctypes.get_errno(), "inotify_init1 failed")
        self._libc, self._fd = libc, fd
        self.root = Path(root)
        self.max_watches = max_watches
        self.skip = skip
        self._watches: dict[int, Path] = {}
        self._add(self.root)
        with os.scandir(self.root) as entries:
            for entry in entries:
                if entry.name not in skip and entry.is_dir(follow_symlinks=False):
                    self._add(self.root / entry.name)

    def _add(self, path: Path) -> None:
        if len(self._watches) >= self.max_watches:
            return
        wd = self._libc.inotify_add_watch(
            self._fd, os.fsencode(path), MASK | IN_ONLYDIR | IN_DONT_FOLLOW
        )
        if wd >= 0:
            self._watches[wd] = path

    def changed(self) -> bool:
        """Drain the pending events; True if anything happened since the last call."""
        happened = False
        while True:
            try:
                data = os.read(self._fd, 64 * 1024)
            except BlockingIOError:
                return happened
            except OSError:
                return True  # cannot tell: let the caller scan
            if not data:
                return happened
            happened = True
            pos = 0
            while pos + _EVENT.size <= len(data):
                wd, mask, _cookie, length = _EVENT.unpack_from(data, pos)
                raw = data[pos + _EVENT.size : pos + _EVENT.size + length].rstrip(b"\0")
                pos += _EVENT.size + length
                parent = self._watches.get(wd)
                if mask & IN_Q_OVERFLOW or parent is None:
                    continue
                if parent == self.root and mask & IN_ISDIR and mask & (IN_CREATE | IN_MOVED_TO):
                    name = os.fsdecode(raw)
                    if name not in self.skip:
                        self._add(self.root / name)

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


def make_notifier(root: Path, max_watches: int = 64, skip: frozenset[str] = frozenset()):
    """An :class:`Inotify` on ``root``, or None where the platform has no inotify."""
    try:
        return Inotify(root, max_watches, skip)
    except (OSError, AttributeError):
        return None
