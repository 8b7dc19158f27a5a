"""The container, checked without a Docker engine: lint, and the production dependency set."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tests.container_env import (
    DOCKERFILE,
    FORBIDDEN,
    build_production_env,
    builder_sources,
    distributions,
    installed_size,
)

BIN = Path(sys.executable).parent


def test_hadolint_passes():
    result = subprocess.run(
        [str(BIN / "hadolint"), str(DOCKERFILE)], capture_output=True, text=True, timeout=120
    )
    assert result.returncode == 0, result.stdout + result.stderr


def test_production_stage_copies_no_ground_code():
    sources = builder_sources()
    assert "flight_bundle" in sources and "schemas" in sources
    assert not {"twin", "pipeline", "missions", "tests"} & set(sources)


def test_production_stage_has_no_compiler_or_cache():
    text = DOCKERFILE.read_text()
    production = text.split("AS production", 1)[1].split("\nFROM ", 1)[0]
    assert "PIP_NO_CACHE_DIR=1" in production
    assert "USER " in production and "HEALTHCHECK" in production
    assert "apt-get" not in production and "gcc" not in production


@pytest.fixture(scope="module")
def production_env(tmp_path_factory):
    return build_production_env(tmp_path_factory.mktemp("prod"))


@pytest.mark.slow
def test_production_env_has_no_training_package(production_env):
    installed = set(distributions(production_env))
    assert "numpy" in installed and "zstandard" in installed
    assert not installed & FORBIDDEN, installed & FORBIDDEN


@pytest.mark.slow
def test_production_env_is_under_150_mb(production_env):
    # Issue 9's size limit on the installed production dependency set (a size, not a timing).
    assert installed_size(production_env) < 150 * 2**20


@pytest.mark.slow
def test_flight_bundle_imports_in_production_env(production_env):
    code = (
        "import flight_bundle, pkgutil, importlib\n"
        "for m in pkgutil.iter_modules(flight_bundle.__path__):\n"
        "    importlib.import_module('flight_bundle.' + m.name)\n"
    )
    result = subprocess.run(
        [str(production_env / "bin" / "python"), "-c", code], capture_output=True, text=True, cwd="/"
    )
    assert result.returncode == 0, result.stderr


@pytest.mark.slow
def test_production_env_serves_a_bundle_on_replayed_telemetry(production_env, tmp_path, lime):
    from tests.flight_bundle.conftest import build_bundle
    from tests.flight_bundle.test_serve import write_replay

    built = build_bundle(tmp_path / "b", lime)  # made on the ground side, served from the slim env
    replay = write_replay(tmp_path / "t.jsonl")
    outbox, beat = tmp_path / "outbox", tmp_path / "hb.json"
    exe = production_env / "bin" / "flight-bundle"
    result = subprocess.run(
        [str(exe), "serve", str(built.archive), "--telemetry", str(replay), "--outbox", str(outbox),
         "--exchange", str(tmp_path / "exchange"), "--heartbeat", str(beat)],
        capture_output=True, text=True, timeout=120, cwd="/",
    )
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout.strip().splitlines()[-1])
    assert summary["cycles"] == 12 and summary["recommendations"] == 10 and summary["refused"] == 2
    assert list(outbox.iterdir()), "no downlink packets written"
    health = subprocess.run([str(exe), "health", "--heartbeat", str(beat)], capture_output=True, text=True)
    assert health.returncode == 0 and health.stdout.startswith("healthy"), health.stderr
