"""The exchange directory's own folders (``archive/``, ``rejected/``): never followed out.

The ground writes to the exchange directory, so any name in it may be replaced at any time, the
watcher's folders too. Moves are made relative to directory descriptors, the folder opened with
``O_NOFOLLOW``, so a folder replaced by a link never takes an entry out of the exchange
directory; and each scan checks the folders from its own listing, setting aside one that is no
longer a real directory (the link itself is renamed, never followed) and making it afresh.
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Iterable, Mapping
from pathlib import Path

_O_DIRECTORY = getattr(os, "O_DIRECTORY", 0)


class MoveRefused(Exception):  # noqa: N818 - a refusal, reported as an event, not an error
    """An entry could not be moved, or would have been moved through a link; says why."""


def _stamp() -> str:
    return time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())


def plan_name(exchange: Path, entry: str, folder: str) -> str:
    """A fresh name in ``exchange/folder`` for ``entry``: a time stamp and a cleaned name."""
    clean = "".join(c if c.isalnum() or c in "._-" else "_" for c in entry)[:64] or "_"
    clean = clean.lstrip(".") or "_"
    base = f"{_stamp()}-{clean}"
    dest, n = base, 1
    while os.path.lexists(exchange / folder / dest) or \
            os.path.lexists(exchange / folder / f"{dest}.reason"):
        n += 1
        dest = f"{base}-{n}"
    return dest


def move_into(exchange: Path, entry: str, folder: str, dest: str, note: str) -> str:
    """Rename ``exchange/entry`` to ``exchange/folder/dest`` and write ``dest.reason`` there.

    Returns:
        ``folder/dest``.

    Raises:
        MoveRefused: ``folder`` is not a real directory of the same file system, or the
            rename failed (read-only, gone); nothing was moved.
    """
    try:
        ex_fd = os.open(exchange, os.O_RDONLY | _O_DIRECTORY)
    except OSError as exc:
        raise MoveRefused(f"{exchange}: cannot open ({exc.strerror})") from exc
    try:
        try:
            sub_fd = os.open(folder, os.O_RDONLY | _O_DIRECTORY | os.O_NOFOLLOW, dir_fd=ex_fd)
        except OSError as exc:
            raise MoveRefused(f"{exchange / folder}: not a real directory ({exc.strerror}); "
                              "nothing is moved through it") from exc
        try:
            if os.fstat(sub_fd).st_dev != os.fstat(ex_fd).st_dev:
                raise MoveRefused(f"{exchange / folder}: on another file system; nothing is "
                                  "moved there")
            try:
                os.rename(entry, dest, src_dir_fd=ex_fd, dst_dir_fd=sub_fd)
            except OSError as exc:
                raise MoveRefused(f"{entry[:80]}: cannot be moved to {folder}/ "
                                  f"({exc.strerror})") from exc
            with contextlib.suppress(OSError):  # the event carries the reason too
                fd = os.open(f"{dest}.reason",
                             os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o644,
                             dir_fd=sub_fd)
                with os.fdopen(fd, "w", encoding="utf-8") as fh:
                    fh.write(note + "\n")
        finally:
            os.close(sub_fd)
    finally:
        os.close(ex_fd)
    return f"{folder}/{dest}"


def check_reserved(exchange: Path, listed: Mapping[str, os.DirEntry],
                   names: Iterable[str]) -> list[str]:
    """Each of ``names`` must be a real directory in ``exchange``; one missing is made, one
    replaced by a link or a file is renamed aside and made afresh.

    Args:
        exchange: The exchange directory.
        listed: The entries of ``names`` its scan listed (their type comes with the listing:
            no extra system call when all is well).
        names: The folders to check.

    Returns:
        One line per folder found replaced, for an event.
    """
    found = []
    for sub in names:
        path = exchange / sub
        entry = listed.get(sub)
        if entry is None:
            with contextlib.suppress(OSError):
                os.mkdir(path)
            continue
        try:
            if entry.is_dir(follow_symlinks=False):
                continue
            link = entry.is_symlink()
        except OSError:
            continue
        what = "a symbolic link" if link else "not a directory"
        if link:
            with contextlib.suppress(OSError):
                what += f" to {os.readlink(path)[:120]!r}"
        aside = f"{sub}.displaced-{_stamp()}"
        try:
            os.rename(path, exchange / aside)
            os.mkdir(path)
            found.append(f"{path}: replaced by {what}; nothing was moved through it: it was "
                         f"renamed {aside!r} (refused as an entry next) and {sub}/ made again")
        except OSError as exc:
            found.append(f"{path}: replaced by {what} and cannot be renamed aside "
                         f"({exc.strerror}); entries are not moved there")
    return found
