"""Progress bars for the ``pipeline`` commands: a stage :class:`~pipeline.progress.Progress` drawn
with rich on stderr."""

from __future__ import annotations

from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from pipeline.cli.common import err


class _RichTask:
    def __init__(self, progress: Progress, task_id: TaskID):
        self._progress = progress
        self._id = task_id

    def advance(self, amount: float = 1.0) -> None:
        self._progress.advance(self._id, amount)

    def update(self, completed: float, total: float | None = None) -> None:
        if total is None:
            self._progress.update(self._id, completed=completed)
        else:
            self._progress.update(self._id, completed=completed, total=total)

    def done(self) -> None:
        task = self._progress.tasks[self._progress.task_ids.index(self._id)]
        if task.total is not None:
            self._progress.update(self._id, completed=task.total)
        self._progress.stop_task(self._id)


class RichProgress:
    """A :class:`pipeline.progress.Progress` drawn with rich bars on stderr."""

    def __init__(self) -> None:
        self.bars = Progress(
            TextColumn("[bold blue]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            console=err,
            transient=False,
        )

    def __enter__(self) -> RichProgress:
        self.bars.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.bars.stop()

    def task(self, description: str, total: float | None) -> _RichTask:
        return _RichTask(self.bars, self.bars.add_task(description, total=total))

    def log(self, message: str) -> None:
        self.bars.console.print(message, markup=False, highlight=False)
