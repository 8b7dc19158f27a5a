"""The ground image: the whole pipeline, built offline from the host's wheels (CPU torch)."""

from __future__ import annotations

import json
import subprocess

import pytest

from container import build

pytestmark = pytest.mark.slow  # the first build installs torch: minutes


def _run(docker, image, *args, entrypoint=None):
    cmd = [docker, "run", "--rm", "--network=none", "--read-only", "--tmpfs=/tmp"]
    if entrypoint:
        cmd += ["--entrypoint", entrypoint]
    result = subprocess.run([*cmd, image, *args], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    return result.stdout


def test_ground_image_runs_the_pipeline_with_cpu_torch(docker, ground_image):
    assert "downlink" in _run(docker, ground_image, "--help")
    got = json.loads(_run(docker, ground_image, "-c",
                          "import json, torch, stable_baselines3, twin, pipeline, flight_bundle; "
                          "print(json.dumps({'torch': torch.__version__, "
                          "'cuda': torch.version.cuda}))", entrypoint="python"))
    assert got["torch"].startswith("2.13.0") and got["cuda"] is None, got
    # the mission file validates inside the image as on the host
    out = _run(docker, ground_image, "-c",
               "from schemas.loader import load_mission; print(load_mission('missions/lime.yaml').name)",
               entrypoint="python")
    assert out.strip() == "lime"
    labels = json.loads(subprocess.run(
        [docker, "image", "inspect", "--format", "{{json .Config.Labels}}", ground_image],
        capture_output=True, text=True, check=True).stdout)
    assert labels["org.opencontainers.image.version"] == build.project_version()
