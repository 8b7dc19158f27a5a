"""pipeline emulate: the bundle flies the twin over localhost UDP like it does in process."""

from __future__ import annotations

import json

import pytest

from flight_bundle import load_bundle
from pipeline.emulate import autonomous_copy, emulate
from tests.flight_bundle.conftest import build_bundle


@pytest.mark.slow
@pytest.mark.parametrize(
    ("overrides", "fails"), [((), None), (("battery.capacity=1 W*h",), True)]
)
def test_closed_loop_matches_in_process_survival(tmp_path, overrides, fails):
    from schemas.loader import load_mission

    mission = load_mission("missions/lime.yaml", list(overrides))
    built = build_bundle(tmp_path / "b", mission, seed=5)
    result = emulate(mission, built.archive, tmp_path / "work", seed=3, duration_s=0.5 * 86400)
    closed, local = result.closed_loop, result.in_process
    assert closed.terminated is local.terminated
    if fails is not None:  # the lime episode itself may end either way as the twin evolves
        assert closed.terminated is fails
    assert closed.steps == local.steps and closed.steps > 10
    assert result.survival_matches, result.summary()
    assert result.action_disagreements == 0
    assert closed.no_command == 0
    if fails:
        assert closed.failure == local.failure == "battery_depleted"
        assert closed.survival_s < 0.5 * 86400
    assert len(set(closed.actions)) > 1 or closed.steps < 20  # the policy really switched modes
    summary = json.loads((tmp_path / "work" / "emulation.json").read_text())
    assert summary["survival_matches"] is True


def test_autonomous_copy_is_a_separate_verified_bundle(tmp_path, lime):
    built = build_bundle(tmp_path / "b", lime, seed=5)
    copy = autonomous_copy(built.directory, tmp_path / "work")
    b = load_bundle(copy)
    assert all(b.authority.of(a) == "autonomous" for a in b.action_spec.names)
    assert "every action autonomous" in b.manifest.note
    assert load_bundle(built.directory).authority.of("charge") == "recommend"  # untouched


@pytest.mark.slow
def test_streams_to_an_already_running_serve(tmp_path, lime):
    """--port: the operator's own serve process; recommend-only actions send nothing back."""
    import subprocess
    import sys

    built = build_bundle(tmp_path / "b", lime, seed=5)
    proc = subprocess.Popen(
        [sys.executable, "-m", "flight_bundle.onboard_cli", "serve", str(built.directory),
         "--telemetry", "udp:0", "--outbox", str(tmp_path / "out"), "--announce"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )
    try:
        port = int(proc.stderr.readline().split(":")[1])
        import pipeline.emulate as em

        em_timeout, em.REPLY_TIMEOUT_S = em.REPLY_TIMEOUT_S, 0.2
        try:
            result = emulate(lime, built.directory, tmp_path / "work", seed=3,
                             duration_s=3 * 300.0, port=port)
        finally:
            em.REPLY_TIMEOUT_S = em_timeout
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    assert result.closed_loop.no_command == result.closed_loop.steps == 3
