"""Fixtures of the drop-in update tests (helpers: :mod:`tests.flight_bundle.updates.kit`)."""

from __future__ import annotations

import pytest

from tests.flight_bundle.updates.kit import build_bundle


@pytest.fixture
def kit(tmp_path, lime):
    from pipeline.signing import keygen

    keys = tmp_path / "keys"
    keygen(keys)
    bundle = build_bundle(tmp_path, lime, keys)
    exchange = tmp_path / "exchange"
    exchange.mkdir()
    return {"tmp": tmp_path, "keys": keys, "bundle": bundle, "exchange": exchange,
            "mission": lime}
