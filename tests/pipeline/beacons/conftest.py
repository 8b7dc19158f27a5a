"""Fixtures for the beacon ingest tests: the real frames of tests/data/satnogs/ and the decoders.

``satnogs-decoders`` is the optional extra ``satnogs`` (``make test`` installs it): without it
these tests skip, except under ``CI=true``, where they fail.
"""

from __future__ import annotations

import importlib.util
import os
from pathlib import Path

import pytest

DATA = Path(__file__).resolve().parents[2] / "data" / "satnogs"


@pytest.fixture(scope="session")
def satnogs() -> None:
    if importlib.util.find_spec("satnogsdecoders") is None:
        message = "satnogs-decoders is not installed (the optional extra 'satnogs')"
        if os.environ.get("CI") == "true":
            pytest.fail(message + "; CI installs it")
        pytest.skip(message)


@pytest.fixture(scope="session")
def cpsat_mission():
    from schemas.loader import load_mission

    return load_mission(DATA / "cpsat.yaml")


def cpsat_frames() -> dict[int, bytes]:
    """CPSat's ten frames by beacon mode (the mode is byte 32 of the frame)."""
    lines = (DATA / "cpsat_frames.hex").read_text().splitlines()
    frames = [bytes.fromhex(line) for line in lines if line and not line.startswith("#")]
    return {frame[32]: frame for frame in frames}
