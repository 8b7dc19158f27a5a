"""Run directories: input-hash keyed stage outputs, written atomically.

Layout of one run dir (default ``runs/<mission>/<config hash>/``)::

    mission.yaml            the composed mission (with units; loads with ``pipeline check``)
    mission.json            the resolved mission in SI, as the stages saw it
    run.json                what the last run did: each stage's status, key, dir, summary
    <stage>/                a finished stage output, with <stage>/stage.json (key, digest, summary)
    .<stage>.partial-<key>/ a stage being written (or killed mid-way); never read as finished
    .lock                   held (flock) while a ``pipeline run`` uses the dir

A stage output counts as finished only when ``<stage>/stage.json`` exists and names the key the
runner computed. The key hashes the stage's config part with the content digests of its upstream
outputs, so changing a training setting changes the train key (and, through the new train
digest, every key after it) but not the twin's.

A stage writes into its partial dir; :meth:`RunDir.commit` writes ``stage.json`` last and then
swaps the dir into place with renames, so a crash at any point leaves either the old finished
output, no output, or the new one, never a half-written dir under the stage's name.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import shutil
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from pydantic import BaseModel

from schemas.errors import StageError

STAGE_RECORD = "stage.json"
KEY_CHARS = 16


def canonical(obj: Any) -> Any:
    """A JSON-able, order-stable form of a config key (models, mappings, sequences, numbers)."""
    if isinstance(obj, BaseModel):
        return canonical(obj.model_dump(mode="json", by_alias=True))
    if isinstance(obj, dict):
        return {str(k): canonical(v) for k, v in sorted(obj.items(), key=lambda kv: str(kv[0]))}
    if isinstance(obj, list | tuple):
        return [canonical(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    if obj is None or isinstance(obj, bool | int | float | str):
        return obj
    if hasattr(obj, "tolist"):  # numpy scalars and arrays
        return canonical(obj.tolist())
    raise StageError(
        f"config key: cannot hash a {type(obj).__name__} ({obj!r}); "
        "hint: a stage's config_key must return models, dicts, lists, numbers or strings"
    )


def stage_key(name: str, version: Any, config: Any, upstream: dict[str, str]) -> str:
    """The sha256 of a stage's name, code version, config part and upstream digests."""
    payload = {"stage": name, "version": version, "config": canonical(config), "upstream": upstream}
    text = json.dumps(payload, sort_keys=True, separators=(",", ":"), allow_nan=True)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def dir_digest(path: Path) -> str:
    """The sha256 over every file's relative path and bytes (``stage.json`` excluded)."""
    h = hashlib.sha256()
    for file in sorted(p for p in Path(path).rglob("*") if p.is_file()):
        rel = file.relative_to(path).as_posix()
        if rel == STAGE_RECORD:
            continue
        h.update(rel.encode("utf-8") + b"\0")
        with file.open("rb") as f:
            for chunk in iter(lambda f=f: f.read(1 << 20), b""):
                h.update(chunk)
        h.update(b"\0")
    return h.hexdigest()


def write_json_atomic(path: Path, data: Any) -> None:
    """Write JSON to a temporary name beside ``path``, then rename it into place."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:8]}.tmp")
    tmp.write_text(json.dumps(data, indent=2, sort_keys=False, default=str) + "\n", encoding="utf-8")
    os.replace(tmp, path)


def write_text_atomic(path: Path, text: str) -> None:
    """Write text to a temporary name beside ``path``, then rename it into place."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:8]}.tmp")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


class RunDir:
    """One run directory (see the module docstring for its layout)."""

    def __init__(self, root: Path):
        self.root = Path(root)

    def output(self, stage: str) -> Path:
        """Where a stage's finished output lives."""
        return self.root / stage

    def partial(self, stage: str, key: str) -> Path:
        """Where a stage with this key is written before it is finished."""
        return self.root / f".{stage}.partial-{key[:KEY_CHARS]}"

    def record(self, stage: str) -> dict[str, Any] | None:
        """The finished output's ``stage.json``, or None when there is none (or it is damaged)."""
        try:
            data = json.loads((self.output(stage) / STAGE_RECORD).read_text(encoding="utf-8"))
        except (FileNotFoundError, NotADirectoryError, json.JSONDecodeError):
            return None
        return data if isinstance(data, dict) and "key" in data and "digest" in data else None

    def finished(self, stage: str, key: str) -> dict[str, Any] | None:
        """The record of a finished output with exactly this key, else None."""
        record = self.record(stage)
        return record if record is not None and record["key"] == key else None

    def begin(self, stage: str, key: str, resumable: bool) -> tuple[Path, bool]:
        """Prepare the partial dir for a stage run.

        Partial dirs of the same stage with other keys are removed (their config is gone). A
        resumable stage gets its existing partial dir back; any other starts empty.

        Returns:
            ``(partial_dir, resuming)``; ``resuming`` is True when a half-written dir was kept.
        """
        self.root.mkdir(parents=True, exist_ok=True)
        target = self.partial(stage, key)
        for stale in self.root.glob(f".{stage}.partial-*"):
            if stale != target:
                shutil.rmtree(stale, ignore_errors=True)
        resuming = False
        if target.exists():
            if resumable and any(target.iterdir()):
                resuming = True
            else:
                shutil.rmtree(target)
        target.mkdir(parents=True, exist_ok=True)
        return target, resuming

    def commit(
        self, stage: str, key: str, partial: Path, summary: dict[str, Any], started: float
    ) -> dict[str, Any]:
        """Record a finished stage and swap its partial dir into place atomically."""
        record = {
            "stage": stage,
            "key": key,
            "digest": dir_digest(partial),
            "started": time.strftime("%Y-%m-%dT%H:%M:%S", time.localtime(started)),
            "duration_s": round(time.time() - started, 3),
            "summary": summary,
        }
        write_json_atomic(partial / STAGE_RECORD, record)
        self._publish(stage, partial)
        return record

    def _publish(self, stage: str, partial: Path) -> None:
        """Rename a finished partial output into place, replacing an older one atomically."""
        final = self.output(stage)
        old = None
        if final.exists() or final.is_symlink():
            old = self.root / f".{stage}.old-{uuid.uuid4().hex[:8]}"
            os.replace(final, old)
        os.replace(partial, final)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)

    def find_elsewhere(self, stage: str, key: str) -> Path | None:
        """A finished output with this key in a sibling run dir (same parent), if any."""
        parent = self.root.parent
        if not parent.is_dir():
            return None
        for other in sorted(parent.iterdir()):
            if other == self.root or not other.is_dir() or other.is_symlink():
                continue
            record = RunDir(other).finished(stage, key)
            if record is not None:
                return other / stage
        return None

    def adopt(self, stage: str, key: str, source: Path) -> dict[str, Any]:
        """Copy a finished output from elsewhere into this run dir (atomically)."""
        partial, _ = self.begin(stage, key, resumable=False)
        shutil.rmtree(partial)
        shutil.copytree(source, partial, symlinks=True)
        record = json.loads((partial / STAGE_RECORD).read_text(encoding="utf-8"))
        self._publish(stage, partial)
        return record

    @contextlib.contextmanager
    def lock(self) -> Iterator[None]:
        """Hold the run dir's lock (released by the OS even after ``kill -9``)."""
        self.root.mkdir(parents=True, exist_ok=True)
        with (self.root / ".lock").open("w") as handle:
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError as exc:
                raise StageError(
                    f"{self.root}: another `pipeline run` is using this run dir; "
                    "hint: wait for it, or pass --out to use another dir"
                ) from exc
            try:
                yield
            finally:
                fcntl.flock(handle, fcntl.LOCK_UN)
