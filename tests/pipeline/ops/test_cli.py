"""pipeline ops: the commands print the ledger's answers and exit non-zero on refusal."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from pipeline.cli.app import app

runner = CliRunner()


def ops(*args):
    return runner.invoke(app, ["ops", *map(str, args)])


def test_ingest_status_review_and_a_refused_promotion(flown, lime_path, tmp_path):
    where = ("--ops", tmp_path / "ops")
    r = ops("ingest", lime_path, flown.outbox, *where)
    assert r.exit_code == 0, r.output
    assert "289 new decisions" in r.output
    r = ops("pending", lime_path, *where, "--limit", 3)
    first = int(r.output.split(":")[0])
    assert r.exit_code == 0 and "(superseded)" in r.output
    r = ops("review", lime_path, first, "reject", "--operator", "alice", "--reason", "too hot",
            *where)
    assert r.exit_code == 0 and f"decision {first} rejected by alice" in r.output
    r = ops("status", lime_path, "--bundle", flown.bundle, "--json", *where)
    rows = json.loads(r.output)["actions"]
    assert {s["action"] for s in rows} == set(flown.mission.action_spec.names)
    assert sum(s["counts"]["rejected"] for s in rows) == 1
    r = ops("promote", lime_path, "drift", "--bundle", flown.bundle, "--key", flown.keys, *where)
    assert r.exit_code == 2 and "refused, criteria not met" in r.output
    assert not (tmp_path / "ops" / "uplink").exists() or not any((tmp_path / "ops" / "uplink").iterdir())
    assert "min_reviewed: " in r.output and "more reviewed recommendations" in r.output
