"""The project's error hierarchy.

Every error a user can cause derives from :class:`PipelineError`. Messages follow one form:
``where: field: expected ..., got ... (hint)``. A :class:`ConfigError` can carry many problems
so that a bad mission file is reported in one go.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass


class PipelineError(Exception):
    """Root of every error this project raises on purpose."""


@dataclass(frozen=True)
class Problem:
    """One thing wrong with an input: where it is, and what is wrong.

    Attributes:
        where: The file (or other source) the problem is in.
        field: Dotted path of the field, empty when the problem is the whole file.
        message: What was expected and what came, with a hint where one helps.
    """

    where: str
    field: str
    message: str

    def __str__(self) -> str:
        if self.field:
            return f"{self.where}: {self.field}: {self.message}"
        return f"{self.where}: {self.message}"


class ConfigError(PipelineError):
    """A mission or stage configuration is invalid. Holds every problem found."""

    def __init__(self, problems: Sequence[Problem] | str):
        if isinstance(problems, str):
            problems = [Problem(where="config", field="", message=problems)]
        self.problems: tuple[Problem, ...] = tuple(problems)
        super().__init__("\n".join(str(p) for p in self.problems))


class UnitError(PipelineError):
    """A quantity has no unit, an unknown unit, or a unit of the wrong dimension."""


class TelemetryError(PipelineError):
    """A telemetry record cannot be translated into an observation."""


class PacketError(PipelineError):
    """A downlink packet is damaged, foreign, or of an unknown schema version."""


class UpdateError(PipelineError):
    """A drop-in update is incomplete, unsigned, stale, hostile, or fails validation."""


class BundleError(PipelineError):
    """A flight bundle is missing files, tampered with, or inconsistent."""


class StageError(PipelineError):
    """A pipeline stage failed; the message names the stage and the cause."""
