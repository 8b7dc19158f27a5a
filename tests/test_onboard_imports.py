"""Importing every flight_bundle module pulls in no ground package (checked in a fresh process).

import-linter checks the static imports; this test checks what really lands in ``sys.modules``,
including imports done inside functions at import time and transitive third-party imports.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

FORBIDDEN = (
    "torch", "stable_baselines3", "gymnasium", "hydra", "omegaconf", "polars", "pyarrow",
    "matplotlib", "unyt", "sympy", "yaml", "typer", "rich", "twin", "pipeline",
    "schemas.mission", "schemas.quantity", "schemas.loader", "schemas.settings",
)

CHECKER = r"""
import importlib, json, sys
modules, forbidden = json.loads(sys.argv[1]), json.loads(sys.argv[2])
for name in modules:
    importlib.import_module(name)
bad = sorted(m for m in sys.modules if any(m == f or m.startswith(f + ".") for f in forbidden))
print(json.dumps(bad))
"""


def onboard_modules() -> list[str]:
    names = []
    for path in sorted((ROOT / "flight_bundle").rglob("*.py")):
        parts = path.relative_to(ROOT).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        names.append(".".join(parts))
    return names


def imported_forbidden(modules: list[str]) -> list[str]:
    proc = subprocess.run(
        [sys.executable, "-c", CHECKER, json.dumps(modules), json.dumps(FORBIDDEN)],
        capture_output=True, text=True, cwd=ROOT, timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def test_every_flight_bundle_module_imports_no_ground_package():
    modules = onboard_modules()
    assert {"flight_bundle.bundle", "flight_bundle.translator", "flight_bundle.serve",
            "flight_bundle.onboard_cli"} <= set(modules)
    assert imported_forbidden(modules) == []


def test_the_check_sees_a_forbidden_import():
    """The checker is not vacuous: schemas.loader brings in yaml and schemas.quantity."""
    bad = imported_forbidden(["schemas.loader"])
    assert {"yaml", "schemas.quantity", "schemas.loader"} <= set(bad)
