"""A served bundle's outbox decodes to Parquet; replay, compare and plot on the ground."""

from __future__ import annotations

import polars as pl
import pytest
from typer.testing import CliRunner

from flight_bundle.bundle import load_bundle
from flight_bundle.downlink import config_for_bundle
from flight_bundle.serve import serve
from pipeline.downlink.compare import compare, load_decisions
from pipeline.downlink.decode import decode, packet_config_for, write_tables
from pipeline.downlink.replay import replay
from schemas.bundle import DownlinkConfig
from schemas.errors import BundleError, PacketError

N_RECORDS = 97  # a bit over 8 h of 300 s decisions: two pass windows of 6 h


@pytest.fixture(scope="module")
def site(lime, tmp_path_factory):
    """A bundle shipping the mission's packet config, its telemetry (CSV and Parquet), and
    the outbox of a served run."""
    import gymnasium as gym
    import numpy as np
    import torch
    from stable_baselines3.common.policies import ActorCriticPolicy

    from pipeline.telemetry_writer import rollout_records, write_telemetry
    from pipeline.training.export import bundle_files, export_policy, make_manifest, write_bundle
    from schemas.bundle import ValidationSummary

    tmp = tmp_path_factory.mktemp("ground")
    torch.manual_seed(1)
    spec = lime.observation_spec
    policy = ActorCriticPolicy(
        gym.spaces.Box(-np.inf, np.inf, shape=(spec.size,), dtype=np.float32),
        gym.spaces.Discrete(len(lime.action_spec.actions)), lr_schedule=lambda _: 3e-4,
        net_arch=dict(pi=[32], vf=[32]),
    )
    with torch.no_grad():
        policy.action_net.weight.mul_(100.0)
    meta, arrays = export_policy(policy, spec, lime.action_spec.names)
    config = packet_config_for(lime)
    downlink = DownlinkConfig(health_every_cycles=40, max_packet_bytes=config.max_packet_bytes,
                              byte_budget_per_pass=config.byte_budget_per_pass,
                              settings=config.model_dump(mode="json"))
    files = bundle_files(meta, arrays, spec, lime.action_spec, lime.translator_config, downlink)
    manifest = make_manifest(lime.name, files, ValidationSummary(passed=True), spec.size,
                             meta.action_names)
    write_bundle(files, manifest, tmp / "bundle", None)
    records = rollout_records(lime, seed=3, duration_s=300.0 * (N_RECORDS - 1))
    records[10]["EPS_BATT_V"] = 99.0  # out of range: a refused cycle with its problem
    csv = write_telemetry(tmp / "tlm.csv", lime, records)
    units = {c.column: c.unit for c in lime.translator_config.columns}
    pl.DataFrame(records).rename(
        {c: f"{c} [{u}]" if u else c for c, u in units.items()}
    ).write_parquet(tmp / "tlm.parquet")
    runtime = serve(tmp / "bundle", str(csv), tmp / "outbox", install_signals=False)
    return {"tmp": tmp, "bundle": tmp / "bundle", "csv": csv, "parquet": tmp / "tlm.parquet",
            "outbox": tmp / "outbox", "runtime": runtime, "config": config}


def test_bundle_ships_the_missions_packet_config(site, lime):
    got = config_for_bundle(load_bundle(site["bundle"]))
    assert got == site["config"]
    assert got.time_step_s == pytest.approx(1e-3)  # lime.yaml: time_precision "1 ms"


def test_a_bundle_with_foreign_downlink_settings_is_refused_by_name(site):
    b = load_bundle(site["bundle"])
    bad = type("B", (), {"downlink": DownlinkConfig(settings={"pass_interval": "6 h"})})()
    with pytest.raises(BundleError, match="downlink.json: settings: expected the resolved"):
        config_for_bundle(bad)
    assert b.downlink.settings  # the real one is not empty


def test_served_outbox_decodes_to_parquet_with_every_cycle(site, tmp_path):
    assert list(site["outbox"].glob("*.pkt")), "the serve loop wrote no packets"
    assert not (site["outbox"] / "decisions.jsonl").exists()
    d = decode([site["outbox"]])
    assert not d.damaged and not d.gaps
    paths = write_tables(d, tmp_path / "flight.parquet")
    table = pl.read_parquet(paths["decisions"])
    assert table.height == site["runtime"].stats.cycles == N_RECORDS
    assert table["action"].null_count() == 1  # the refused cycle
    refused = table.filter(pl.col("action").is_null())
    assert "EPS_BATT_V" in refused["problems"][0][0]
    events = pl.read_parquet(paths["events"])
    assert {"start", "stop", "health"} <= set(events["kind"].to_list())


def test_serve_can_still_write_json_lines_for_debugging(site, tmp_path):
    serve(site["bundle"], str(site["csv"]), tmp_path / "out", install_signals=False,
          outbox_format="jsonl", max_cycles=5)
    lines = (tmp_path / "out" / "decisions.jsonl").read_text().splitlines()
    assert len(lines) == 5 and not list((tmp_path / "out").glob("*.pkt"))


@pytest.mark.parametrize("source", ["csv", "parquet"])
def test_replay_reproduces_the_onboard_decisions(site, tmp_path, source):
    result = replay(site["bundle"], site[source], tmp_path / "replay")
    assert result.cycles == N_RECORDS and result.refused == 1
    ground, _ = load_decisions([result.tables["decisions"]])
    onboard, _ = load_decisions([site["outbox"]])
    c = compare(onboard, ground)
    assert c.matched == N_RECORDS and c.agree, c.disagreements


def test_replay_refuses_an_outbox_that_holds_packets(site):
    with pytest.raises(PacketError, match="already holds packets"):
        replay(site["bundle"], site["csv"], site["outbox"])


def test_compare_lists_every_disagreement(site):
    onboard, _ = load_decisions([site["outbox"]])
    t = onboard.sort("time [s]")
    times = t["time [s]"].to_list()
    flip = {times[20], times[30]}
    ground = t.with_columns(
        pl.when(pl.col("time [s]").is_in(list(flip))).then(pl.lit("charge"))
        .otherwise(pl.col("action")).alias("action"),
        pl.when(pl.col("time [s]") == times[40]).then(pl.col("prob.drift [1]") + 0.01)
        .otherwise(pl.col("prob.drift [1]")).alias("prob.drift [1]"),
    ).filter(pl.col("time [s]") != times[50])
    expected_actions = sum(1 for i in (20, 30) if t["action"][i] != "charge")
    c = compare(t, ground)
    fields = c.by_field()
    assert c.onboard_only == 1 and c.ground_only == 0 and c.matched == N_RECORDS - 1
    assert fields.get("action", 0) == expected_actions
    assert fields["prob.drift [1]"] == 1 and fields["record"] == 1
    row = c.disagreements.filter(pl.col("field") == "prob.drift [1]")
    assert row["difference"][0] == pytest.approx(-0.01, abs=1e-9)
    assert compare(t, ground, tolerance=0.02).by_field().get("prob.drift [1]") is None


def test_cli_decode_plot_compare_replay(site, tmp_path):
    from pipeline.cli.app import app

    run = CliRunner().invoke
    r = run(app, ["downlink", "decode", str(site["outbox"]), "--out", str(tmp_path / "f.parquet")])
    assert r.exit_code == 0, r.output
    r = run(app, ["downlink", "plot", str(tmp_path / "f.parquet"), "--out", str(tmp_path / "t.png")])
    assert r.exit_code == 0, r.output
    png = (tmp_path / "t.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20_000
    r = run(app, ["replay", str(site["bundle"]), str(site["csv"]), "--out", str(tmp_path / "g")])
    assert r.exit_code == 0, r.output
    assert f"replayed {N_RECORDS} cycles" in r.output
    r = run(app, ["downlink", "compare", str(site["outbox"]), str(tmp_path / "g" / "replay.parquet")])
    assert r.exit_code == 0 and "(they agree)" in r.output, r.output
    r = run(app, ["downlink", "compare", str(site["outbox"]), str(tmp_path / "nowhere")])
    assert r.exit_code == 2 and "no such input" in r.output
    empty = tmp_path / "e.parquet"
    pl.DataFrame({"time [s]": []}, schema={"time [s]": pl.Float64}).write_parquet(empty)
    r = run(app, ["downlink", "plot", str(empty), "--out", str(tmp_path / "e.png")])
    assert r.exit_code == 2 and "no decision records" in r.output
