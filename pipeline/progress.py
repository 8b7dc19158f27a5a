"""Where long ground work reports progress: bars for long work and one-line notes.

A leaf: the stages, the training helpers and the sweep workers report through
:class:`Progress`; the CLI draws it with rich (:mod:`pipeline.cli.progress_bars`), a sweep worker
appends it to the trial log, and tests and library callers pass :class:`NullProgress`.
"""

from __future__ import annotations

from typing import Protocol


class TaskHandle(Protocol):
    """One progress bar."""

    def advance(self, amount: float = 1.0) -> None: ...

    def update(self, completed: float, total: float | None = None) -> None: ...

    def done(self) -> None: ...


class Progress(Protocol):
    """Where a stage reports progress: bars for long work, and one-line notes."""

    def task(self, description: str, total: float | None) -> TaskHandle: ...

    def log(self, message: str) -> None: ...


class _NullTask:
    def advance(self, amount: float = 1.0) -> None:
        pass

    def update(self, completed: float, total: float | None = None) -> None:
        pass

    def done(self) -> None:
        pass


class NullProgress:
    """A :class:`Progress` that shows nothing (tests, library use); keeps the log lines."""

    def __init__(self) -> None:
        self.lines: list[str] = []

    def task(self, description: str, total: float | None) -> TaskHandle:
        return _NullTask()

    def log(self, message: str) -> None:
        self.lines.append(message)
