"""The Dockerfile and the build script, checked without an engine: lint, and what each stage
may see."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

from container import build

ROOT = Path(__file__).resolve().parents[2]
DOCKERFILE = ROOT / "Dockerfile"
BIN = Path(sys.executable).parent
GROUND_PACKAGES = {"twin", "pipeline", "missions", "tests"}


def stage_sources(stage: str, text: str | None = None) -> list[str]:
    """The build-context paths a stage ``COPY``s or bind-mounts, in order (its ``ARG``
    defaults substituted)."""
    sources: list[str] = []
    current = None
    args: dict[str, str] = {}
    for raw in (text if text is not None else DOCKERFILE.read_text()).splitlines():
        line = raw.strip()
        start = re.match(r"FROM\s+\S+\s+AS\s+(\S+)", line, re.IGNORECASE)
        if start:
            current, args = start.group(1), {}
            continue
        if current != stage:
            continue
        arg = re.match(r"ARG\s+(\w+)=(\S+)", line)
        if arg:
            args[arg.group(1)] = arg.group(2)
        line = re.sub(r"\$\{(\w+)\}", lambda m, a=args: a.get(m.group(1), m.group(0)), line)
        if line.upper().startswith("COPY ") and "--from" not in line:
            sources.extend(p.rstrip("/") for p in line.split()[1:-1] if not p.startswith("--"))
        sources.extend(re.findall(r"--mount=type=bind,source=([^,\s]+)", line))
    if not sources:
        raise AssertionError(f"{DOCKERFILE}: no COPY lines in stage {stage!r}")
    return sources


def test_hadolint_passes():
    result = subprocess.run([str(BIN / "hadolint"), str(DOCKERFILE)], capture_output=True,
                            text=True, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr


def test_the_onboard_build_sees_no_ground_code_nor_the_ground_wheels():
    sources = stage_sources("builder")
    assert "flight_bundle" in sources and "schemas" in sources
    assert "container/wheels/onboard" in sources
    assert not GROUND_PACKAGES & set(sources)
    assert not [s for s in sources if "ground" in s]


def test_stage_reader_catches_a_ground_copy():
    bad = "FROM x AS builder\nCOPY flight_bundle/ flight_bundle/\nCOPY twin/ twin/\n"
    assert GROUND_PACKAGES & set(stage_sources("builder", bad)) == {"twin"}


def test_production_stage_is_hardened_and_has_no_build_tools():
    text = DOCKERFILE.read_text()
    production = text.split("AS production", 1)[1].split("\nFROM ", 1)[0]
    assert re.search(r"^USER \$\{APP_UID\}:\$\{APP_UID\}$", production, re.MULTILINE)
    assert "HEALTHCHECK" in production and "flight-bundle" in production
    assert "apt-get" not in production and "gcc" not in production
    assert "pip install" not in production  # the venv comes built from the builder stage
    assert "org.opencontainers.image.version" in production


def test_no_registry_frontend_is_needed():
    # a `# syntax=` line makes BuildKit fetch its frontend image from a registry
    assert not re.search(r"^#\s*syntax=", DOCKERFILE.read_text(), re.MULTILINE | re.IGNORECASE)


def test_wheel_sets_follow_pyproject():
    onboard, ground = build.requirements("onboard"), build.requirements("ground")
    names = {re.split(r"[<>=!~ ;\[]", r, maxsplit=1)[0].lower() for r in onboard}
    assert {"numpy", "pydantic", "zstandard", "pynacl", "spacepackets", "setuptools"} <= names
    assert not {"torch", "stable-baselines3", "gymnasium"} & names
    assert "torch==2.13.0" in ground and set(onboard) <= set(ground)


def test_tags_carry_the_project_version():
    version = build.project_version()
    assert build.tags("production") == [f"cubesat-flight:{version}", "cubesat-flight:latest"]
    assert build.tags("production", "linux/arm64")[0] == f"cubesat-flight-arm64:{version}"


def test_build_script_names_a_missing_engine(monkeypatch, tmp_path):
    monkeypatch.setattr(build, "docker_client", lambda: str(tmp_path / "no-docker"))
    monkeypatch.setattr(build.shutil, "which", lambda name: None)
    monkeypatch.setattr(build.Path, "exists", lambda self: False)
    with pytest.raises(build.BuildError, match="no dockerd is installed"):
        build.start_engine(tmp_path)
