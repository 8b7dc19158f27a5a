"""Check the production container without a Docker engine.

No Docker engine runs on this project's machines, so the production image is checked by
rebuilding its exact dependency set: the files the Dockerfile's builder stage copies go into a
fresh virtual environment with a plain ``pip install``, as the image's ``pip wheel`` + install
does. :mod:`tests.test_container` then looks for forbidden packages, checks the installed size
and serves a bundle from it.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

from schemas.errors import StageError

ROOT = Path(__file__).resolve().parents[1]
DOCKERFILE = ROOT / "Dockerfile"

#: Distributions that must never be in the flight image (training-only or ground-only).
FORBIDDEN = frozenset(
    {
        "torch",
        "stable-baselines3",
        "gymnasium",
        "hydra-core",
        "omegaconf",
        "polars",
        "pyarrow",
        "matplotlib",
        "unyt",
        "sympy",
        "typer",
        "rich",
        "pyyaml",
        "ray",
        "bsk",
    }
)


def builder_sources(dockerfile: Path = DOCKERFILE, stage: str = "builder") -> list[str]:
    """The paths a stage ``COPY``s from the build context, in order.

    Raises:
        StageError: the stage is not in the Dockerfile.
    """
    sources: list[str] = []
    current = None
    for raw in dockerfile.read_text().splitlines():
        line = raw.strip()
        start = re.match(r"FROM\s+\S+\s+AS\s+(\S+)", line, re.IGNORECASE)
        if start:
            current = start.group(1)
            continue
        if current == stage and line.upper().startswith("COPY ") and "--from" not in line:
            parts = line.split()[1:]
            sources.extend(p.rstrip("/") for p in parts[:-1])
    if not sources:
        raise StageError(f"{dockerfile}: no COPY lines found in stage {stage!r}")
    return sources


def build_production_env(dest: Path, python: str = sys.executable) -> Path:
    """Create ``dest/venv`` holding exactly what the production stage installs.

    Returns:
        The venv's directory.

    Raises:
        StageError: venv creation or the install failed (with pip's output).
    """
    context = dest / "context"
    context.mkdir(parents=True, exist_ok=True)
    for source in builder_sources():
        src = ROOT / source
        if src.is_dir():
            shutil.copytree(src, context / source, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy2(src, context / source)
    venv = dest / "venv"
    steps = [
        [python, "-m", "venv", str(venv)],
        [str(venv / "bin" / "pip"), "install", "--quiet", "--disable-pip-version-check", str(context)],
    ]
    for cmd in steps:
        result = subprocess.run(cmd, capture_output=True, text=True, timeout=900)
        if result.returncode != 0:
            raise StageError(f"building the production env: {' '.join(cmd)} failed:\n{result.stderr}")
    return venv


def distributions(venv: Path) -> dict[str, str]:
    """Installed distributions of a venv: normalised name -> version."""
    result = subprocess.run(
        [str(venv / "bin" / "python"), "-m", "pip", "list", "--format=json", "--disable-pip-version-check"],
        capture_output=True,
        text=True,
        check=True,
    )
    return {d["name"].lower().replace("_", "-"): d["version"] for d in json.loads(result.stdout)}


def site_packages(venv: Path) -> Path:
    found = sorted(venv.glob("lib/python*/site-packages"))
    if not found:
        raise StageError(f"{venv}: no site-packages directory")
    return found[0]


def installed_size(venv: Path, exclude: tuple[str, ...] = ("pip", "setuptools", "_distutils_hack")) -> int:
    """[bytes] Size of everything installed in a venv's site-packages, minus pip itself."""
    total = 0
    for entry in site_packages(venv).iterdir():
        if entry.name.split("-")[0].lower() in exclude:
            continue
        files = [entry] if entry.is_file() else [p for p in entry.rglob("*") if p.is_file()]
        total += sum(p.stat().st_size for p in files)
    return total
