"""Fixtures of the container suite: a Docker engine (started here if none runs, stopped only
if started here), the onboard image built from this tree, and a signed bundle to fly in it.

Without an engine the suite skips with the reason; under ``CI=true`` that is a failure.
"""

from __future__ import annotations

import os

import pytest

from container import build
from tests.container.harness import own

IN_CI = os.environ.get("CI", "").lower() == "true"


def _no_engine(reason: str):
    if IN_CI:
        pytest.fail(f"CI=true and no Docker engine: {reason}", pytrace=False)
    pytest.skip(f"no Docker engine here ({reason}); .ci/run installs and starts one")


@pytest.fixture(scope="session")
def engine(tmp_path_factory):
    try:
        eng = build.start_engine(tmp_path_factory.mktemp("dockerd"))
    except build.BuildError as exc:
        _no_engine(str(exc).splitlines()[0])
    yield eng
    eng.stop()  # only a daemon this session started


@pytest.fixture(scope="session")
def docker(engine) -> str:
    return engine.docker


@pytest.fixture(scope="session")
def flight_image(docker) -> str:
    """The onboard image of this tree (base, wheels and layers cached by the engine)."""
    build.ensure_base(docker)
    return build.build_image(docker, "production")


@pytest.fixture(scope="session")
def ground_image(docker) -> str:
    build.ensure_base(docker)
    return build.build_image(docker, "ground")


@pytest.fixture
def site(tmp_path, lime):
    """A signed bundle (fast update limits), its key, and an exchange and outbox for uid 10001."""
    from pipeline.signing import keygen
    from schemas.update import UpdateLimits
    from tests.flight_bundle.updates.kit import build_bundle

    keys = tmp_path / "keys"
    keygen(keys)
    limits = UpdateLimits(poll_interval_s=0.05, settle_s=0.3, health_cycles=3, dry_run_samples=64)
    bundle = build_bundle(tmp_path, lime, keys, limits=limits)
    exchange, outbox = tmp_path / "exchange", tmp_path / "outbox"
    exchange.mkdir()
    outbox.mkdir()
    return {"tmp": tmp_path, "keys": keys, "bundle": bundle, "exchange": own(exchange),
            "outbox": own(outbox), "mission": lime}
