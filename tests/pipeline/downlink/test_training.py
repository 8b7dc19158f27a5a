"""The bundle's trained prefix codes: trained from the twin, shipped, carried by the layout to
the encoder onboard and, in the meta packets, to the ground."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from flight_bundle.bundle import load_bundle
from flight_bundle.downlink import sink_for_bundle
from flight_bundle.runtime import Runtime
from pipeline.downlink.decode import decode
from pipeline.downlink.training import train_for_bundle, twin_telemetry
from schemas.packet import CODES_FILE
from tests.flight_bundle.conftest import build_bundle

DAYS = 2.0  # 8 windows of 6 h, three tiers: 24 bodies to train on


def with_codes(out, lime):
    """A bundle, and the same bundle with its trained codes added to the manifest."""
    from pipeline.training.export import make_manifest, write_bundle
    from schemas.bundle import ValidationSummary

    built = build_bundle(out / "plain", lime)
    plain = load_bundle(built.directory)
    bodies, codes = train_for_bundle(plain, lime, days=DAYS)
    files = {k: v for k, v in plain.files.items() if k != "manifest.json"}
    files[CODES_FILE] = json.dumps(codes).encode()
    manifest = make_manifest(lime.name, files, ValidationSummary(passed=True), lime.observation_spec.size,
                             lime.action_spec.names)
    write_bundle(files, manifest, out / "coded", None)
    return built.directory, out / "coded", bodies


def fly(bundle_dir, outbox, lime, days=1.0, seed=5):
    bundle = load_bundle(bundle_dir)
    sink = sink_for_bundle(bundle, outbox, fsync=False)
    runtime = Runtime(bundle, sink)
    for row in twin_telemetry(lime, bundle.policy, days, seed):
        runtime.cycle(row)
    sink.close()
    return sink


def test_training_is_deterministic_and_gives_codes(tmp_path, lime):
    bundle = load_bundle(build_bundle(tmp_path, lime).directory)
    n, codes = train_for_bundle(bundle, lime, days=DAYS)
    _, again = train_for_bundle(bundle, lime, days=DAYS)
    assert n >= 24 and codes == again
    # the noisy columns get codes (attitude, rates, GPS); the enums, times and counters are left to zstd
    assert {"tlm.ADCS_EST_ROLL", "tlm.ADCS_RATE_X", "tlm.GPS_POS_X"} <= set(codes)
    assert not {"action", "authority", "approval", "cycle", "obs.basis", "time_s"} & set(codes)
    few, no_codes = train_for_bundle(bundle, lime, days=0.1)  # 28 records: one window, 3 bodies
    assert few == 3 and no_codes == {}


def test_the_codes_ride_in_the_layout_and_the_packets_decode_the_same(tmp_path, lime):
    plain_dir, coded_dir, _ = with_codes(tmp_path, lime)
    sink = fly(coded_dir, tmp_path / "outbox", lime)
    assert sink.layout.field("tlm.ADCS_EST_ROLL").code  # the codes ride in the layout
    seen = decode([tmp_path / "outbox"])
    assert not seen.damaged and seen.decisions.height == 288
    plain = fly(plain_dir, tmp_path / "plain-outbox", lime)
    assert not any(f.code for s in plain.layout.streams for f in s.fields)
    ref = decode([tmp_path / "plain-outbox"])
    assert not ref.damaged
    assert seen.decisions.drop("layout_id").equals(ref.decisions.drop("layout_id"))
    coded_bytes = sum(f.stat().st_size for f in (tmp_path / "outbox").glob("*.pkt"))
    assert coded_bytes < sum(f.stat().st_size for f in (tmp_path / "plain-outbox").glob("*.pkt"))


def test_cli_decode_report_compare_plot(tmp_path, lime):
    from pipeline.cli.app import app

    _, coded_dir, _ = with_codes(tmp_path, lime)
    fly(coded_dir, tmp_path / "outbox", lime, days=0.5)
    run = CliRunner().invoke
    out = str(tmp_path / "d.parquet")
    r = run(app, ["downlink", "decode", str(tmp_path / "outbox"), "--out", out])
    assert r.exit_code == 0 and "144 decision rows" in r.output and " 0 damaged" in r.output, r.output
    r = run(app, ["downlink", "report", str(tmp_path / "outbox")])
    # the health events (28) are counted in the events table's title, not listed
    assert r.exit_code == 0 and "Onboard events (health" in r.output and r.output.count("health") == 1, r.output
    r = run(app, ["downlink", "compare", str(tmp_path / "outbox"), out])
    assert r.exit_code == 0 and "144 records lined up" in r.output and "(they agree)" in r.output, r.output
    r = run(app, ["downlink", "plot", str(tmp_path / "outbox"), "--out", str(tmp_path / "t.png")])
    assert r.exit_code == 0 and "plotted 144 decisions" in r.output, r.output


def test_a_mission_can_turn_the_codes_off(tmp_path, lime):
    """``downlink.prefix_codes: false``: the bundle stage trains no codes, and a layout made with
    that setting leaves out codes a bundle does ship."""
    from flight_bundle.downlink import config_for_bundle, layout_for_bundle
    from pipeline.training.export import make_manifest, write_bundle
    from schemas.bundle import ValidationSummary

    plain = load_bundle(build_bundle(tmp_path / "plain", lime).directory)
    files = {k: v for k, v in plain.files.items() if k != "manifest.json"}
    downlink = json.loads(files["downlink.json"])
    downlink["settings"]["prefix_codes"] = False
    files["downlink.json"] = json.dumps(downlink).encode()
    manifest = make_manifest(lime.name, files, ValidationSummary(passed=True), lime.observation_spec.size,
                             lime.action_spec.names)
    write_bundle(files, manifest, tmp_path / "nocodes", None)
    bundle = load_bundle(tmp_path / "nocodes")
    _, codes = train_for_bundle(bundle, lime, days=DAYS)
    assert codes == {}
    _, coded_dir, _ = with_codes(tmp_path / "coded", lime)
    coded = load_bundle(coded_dir)
    config = config_for_bundle(coded)
    assert any(f.code for s in layout_for_bundle(coded, config).streams for f in s.fields)
    off = config.model_copy(update={"prefix_codes": False})
    assert not any(f.code for s in layout_for_bundle(coded, off).streams for f in s.fields)
