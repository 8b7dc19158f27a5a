"""The ``pipeline`` command line: one module per command group, assembled in :mod:`.app`."""

from pipeline.cli.app import main

__all__ = ["main"]
