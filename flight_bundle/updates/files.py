"""Careful file access for the update system: no links followed, writes that survive a power cut.

The exchange directory is written by the ground and may hold anything, so reads never follow a
symbolic link and never read past a limit; the state directory must survive a crash at any
point, so its writes are fsync'd, file and directory.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import stat
from pathlib import Path

from schemas.errors import UpdateError

_READ_CHUNK = 1 << 20


def ensure_real_dir(path: Path) -> None:
    """Create ``path`` as a directory, refusing a link or file planted in its place.

    Raises:
        UpdateError: something that is not a real directory already has that name.
    """
    with contextlib.suppress(FileExistsError):
        os.mkdir(path)
    st = os.lstat(path)
    if not stat.S_ISDIR(st.st_mode):
        raise UpdateError(
            f"{path}: expected a directory of the update watcher, found a "
            f"{'symbolic link' if stat.S_ISLNK(st.st_mode) else 'non-directory'}; the watcher "
            "will not write through it (hint: remove it on the ground side)"
        )


def read_nofollow(path: Path, limit: int) -> bytes:
    """Read at most ``limit`` (+1, to tell a longer file) bytes of a regular file, never
    following a link.

    Raises:
        UpdateError: the path is not a regular file.
        OSError: it cannot be opened (gone, or a link: ``O_NOFOLLOW``).
    """
    fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | getattr(os, "O_NONBLOCK", 0))
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise UpdateError(f"{path}: not a regular file; refused")
        chunks, n = [], 0
        while n <= limit:
            chunk = os.read(fd, min(_READ_CHUNK, limit + 1 - n))
            if not chunk:
                break
            chunks.append(chunk)
            n += len(chunk)
        return b"".join(chunks)
    finally:
        os.close(fd)


def hash_nofollow(path: Path, limit: int) -> str:
    """The sha256 (hex) of what :func:`read_nofollow` reads."""
    return hashlib.sha256(read_nofollow(path, limit)).hexdigest()


def write_durable(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` and fsync it before returning."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
    try:
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view):]
        os.fsync(fd)
    finally:
        os.close(fd)


def replace_durable(path: Path, data: bytes) -> None:
    """Replace ``path`` with ``data`` in one ``os.replace``: a crash leaves the old or the new."""
    tmp = path.with_name(path.name + ".tmp")
    write_durable(tmp, data)
    os.replace(tmp, path)
    fsync_dir(path.parent)


def fsync_dir(path: Path) -> None:
    """fsync a directory so that a rename in it survives a power cut."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
