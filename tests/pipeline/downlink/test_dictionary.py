"""The bundle's trained zstd dictionary and prefix codes: trained from the twin, shipped, used
onboard; the dictionary named by every packet and found on the ground through ``--bundle`` (or
the packet refused by name), the codes carried by the layout."""

from __future__ import annotations

import json

import pytest
import zstandard
from typer.testing import CliRunner

from flight_bundle.bundle import load_bundle
from flight_bundle.downlink import dictionary_id, sink_for_bundle, wire
from flight_bundle.runtime import Runtime
from pipeline.downlink.decode import bundle_dictionaries, decode, split_packets
from pipeline.downlink.tables import train_for_bundle, twin_telemetry
from schemas.packet import CODES_FILE, DICTIONARY_FILE
from tests.flight_bundle.conftest import build_bundle

DAYS = 2.0  # 8 windows of 6 h, three tiers: 24 bodies to train on


def with_dictionary(out, lime):
    """A bundle, and the same bundle with its trained dictionary and codes added to the manifest."""
    from pipeline.training.export import make_manifest, write_bundle
    from schemas.bundle import ValidationSummary

    built = build_bundle(out / "plain", lime)
    plain = load_bundle(built.directory)
    zdict, bodies, codes = train_for_bundle(plain, lime, days=DAYS)
    files = {k: v for k, v in plain.files.items() if k != "manifest.json"}
    files[DICTIONARY_FILE] = zdict
    files[CODES_FILE] = json.dumps(codes).encode()
    manifest = make_manifest(lime.name, files, ValidationSummary(passed=True), lime.observation_spec.size,
                             lime.action_spec.names)
    write_bundle(files, manifest, out / "zdict", None)
    return built.directory, out / "zdict", zdict, bodies


def fly(bundle_dir, outbox, lime, days=1.0, seed=5):
    bundle = load_bundle(bundle_dir)
    sink = sink_for_bundle(bundle, outbox, fsync=False)
    runtime = Runtime(bundle, sink)
    for row in twin_telemetry(lime, bundle.policy, days, seed):
        runtime.cycle(row)
    sink.close()
    return sink


def tier_packets(outbox, layout):
    packets = []
    for f in sorted(outbox.glob("*.pkt")):
        packets += [p for p in split_packets(f.name, f.read_bytes())[0] if layout.stream(p.apid)]
    return packets


def test_training_is_deterministic_and_gives_a_zstd_dictionary(tmp_path, lime):
    bundle = load_bundle(build_bundle(tmp_path, lime).directory)
    a, n, codes = train_for_bundle(bundle, lime, days=DAYS)
    b, _, again = train_for_bundle(bundle, lime, days=DAYS)
    assert n >= 24 and a is not None and a == b and codes == again
    assert 0 < len(a) <= 4096 and dictionary_id(a) != 0
    # the noisy columns get codes (attitude, rates, GPS); the enums, times and counters are left to zstd
    assert {"tlm.ADCS_EST_ROLL", "tlm.ADCS_RATE_X", "tlm.GPS_POS_X"} <= set(codes)
    assert not {"action", "authority", "approval", "cycle", "obs.basis", "time_s"} & set(codes)
    none, few, no_codes = train_for_bundle(bundle, lime, days=0.1)  # 28 records: one window, 3 bodies
    assert none is None and few == 3 and no_codes == {}


def test_packets_name_the_dictionary_and_the_ground_needs_the_bundle(tmp_path, lime):
    plain_dir, zdict_dir, zdict, _ = with_dictionary(tmp_path, lime)
    sink = fly(zdict_dir, tmp_path / "outbox", lime)
    assert sink.layout.dictionary_id == dictionary_id(zdict) != 0
    assert sink.layout.field("tlm.ADCS_EST_ROLL").code  # the codes ride in the layout
    packets = tier_packets(tmp_path / "outbox", sink.layout)
    assert packets and all(p.user_data[0] & wire.FLAG_DICT for p in packets)
    # bare zstd frames (no magic number, no dictionary id: the layout names the dictionary),
    # which only the dictionary opens
    frames = [p.user_data[wire.TIER_HEADER.size:] for p in packets]
    assert not any(f.startswith(b"\x28\xb5\x2f\xfd") for f in frames)
    assert all(wire.tier_decompressor(zdict).decompress(f) for f in frames)
    with pytest.raises(zstandard.ZstdError):
        wire.tier_decompressor().decompress(frames[0])
    # without the dictionary every tier packet is refused, by name, with its id
    blind = decode([tmp_path / "outbox"])
    assert blind.decisions.height == 0 and len(blind.damaged) == len(packets)
    assert all(d.reason.startswith("dictionary missing") and str(dictionary_id(zdict)) in d.reason
               and "--bundle" in d.reason for d in blind.damaged)
    # with the bundle: every record, and the same values as a bundle without a dictionary
    seen = decode([tmp_path / "outbox"], dictionaries=bundle_dictionaries(zdict_dir))
    assert not seen.damaged and seen.decisions.height == 288
    plain = fly(plain_dir, tmp_path / "plain-outbox", lime)
    assert plain.layout.dictionary_id == 0  # a bundle without one still works, without --bundle
    ref = decode([tmp_path / "plain-outbox"])
    assert not ref.damaged
    assert seen.decisions.drop("layout_id").equals(ref.decisions.drop("layout_id"))
    smaller = sum(len(p.raw) for p in packets)
    assert smaller < sum(len(p.raw) for p in tier_packets(tmp_path / "plain-outbox", plain.layout))
    assert bundle_dictionaries(plain_dir) == []
    assert bundle_dictionaries([plain_dir, zdict_dir]) == [zdict]  # several bundles: each one's


def test_cli_decode_takes_the_bundle(tmp_path, lime):
    from pipeline import commands  # noqa: F401  (registers the sub-commands)
    from pipeline.cli.app import app

    _, zdict_dir, _, _ = with_dictionary(tmp_path, lime)
    fly(zdict_dir, tmp_path / "outbox", lime, days=0.5)
    run = CliRunner().invoke
    out = str(tmp_path / "d.parquet")
    r = run(app, ["downlink", "decode", str(tmp_path / "outbox"), "--out", out])
    assert r.exit_code == 0 and "0 decision rows" in r.output and " 0 damaged" not in r.output
    r = run(app, ["downlink", "report", str(tmp_path / "outbox")])
    assert "dictionary missing" in r.output
    r = run(app, ["downlink", "decode", str(tmp_path / "outbox"), "--bundle", str(zdict_dir), "--out", out])
    assert r.exit_code == 0 and "144 decision rows" in r.output and " 0 damaged" in r.output, r.output
    r = run(app, ["downlink", "report", str(tmp_path / "outbox"), "--bundle", str(zdict_dir)])
    # the health events (28) are counted in the events table's title, not listed
    assert r.exit_code == 0 and "Onboard events (health" in r.output and r.output.count("health") == 1, r.output
    r = run(app, ["downlink", "compare", str(tmp_path / "outbox"), out, "--bundle", str(zdict_dir)])
    assert r.exit_code == 0 and "144 records lined up" in r.output and "(they agree)" in r.output, r.output
    r = run(app, ["downlink", "plot", str(tmp_path / "outbox"), "--bundle", str(zdict_dir),
                  "--out", str(tmp_path / "t.png")])
    assert r.exit_code == 0 and "plotted 144 decisions" in r.output, r.output


def test_a_mission_can_keep_the_dictionary_without_the_codes(tmp_path, lime):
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
    zdict, _, codes = train_for_bundle(bundle, lime, days=DAYS)
    assert zdict is not None and codes == {}
    _, coded_dir, _, _ = with_dictionary(tmp_path / "coded", lime)
    coded = load_bundle(coded_dir)
    config = config_for_bundle(coded)
    assert any(f.code for s in layout_for_bundle(coded, config).streams for f in s.fields)
    off = config.model_copy(update={"prefix_codes": False})
    assert not any(f.code for s in layout_for_bundle(coded, off).streams for f in s.fields)


def test_a_flight_sensor_noisier_than_the_twin_goes_as_planes_and_the_report_says_so(tmp_path, lime):
    """Wire schema 8: the bundle's codes were trained on the twin; sun sensors far noisier than
    the twin's are sent as byte planes in their packets (fewer bytes than their codewords),
    decode exactly, and ``report`` lists them; the clean flight lists none of them."""
    import numpy as np

    from pipeline import commands  # noqa: F401  (registers the sub-commands)
    from pipeline.cli.app import app

    _, zdict_dir, _, _ = with_dictionary(tmp_path, lime)
    bundle = load_bundle(zdict_dir)
    sun = ["CSS_SUN_X", "CSS_SUN_Y", "CSS_SUN_Z"]
    assert {f"tlm.{c}" for c in sun} <= set(json.loads(bundle.files[CODES_FILE]))
    rng = np.random.default_rng(1)
    outboxes, sent = {}, []
    for name in ("clean", "noisy"):
        outboxes[name] = tmp_path / name
        sink = sink_for_bundle(bundle, outboxes[name], fsync=False)
        runtime = Runtime(bundle, sink)
        for row in twin_telemetry(lime, bundle.policy, 1.0, 5):
            if name == "noisy":
                row = dict(row, **{c: float(np.clip(row[c] + rng.normal(0, 0.05), -1, 1)) for c in sun})
                sent.append(row)
            runtime.cycle(row)
        sink.close()
    dictionaries = bundle_dictionaries(zdict_dir)
    clean = decode([outboxes["clean"]], dictionaries=dictionaries)
    noisy = decode([outboxes["noisy"]], dictionaries=dictionaries)
    assert not clean.damaged and not noisy.damaged
    # the clean flight: now and then a packet (codes trained on two days of twin); the noisy
    # one: many (here 19 of the 36 the three columns are in)
    def as_planes(d):
        return sum(p.packets for p in d.planes_instead if p.field in {f"tlm.{c}" for c in sun})

    assert as_planes(noisy) >= 5 * max(as_planes(clean), 1), (clean.planes_instead, noisy.planes_instead)
    table = noisy.decisions.sort("cycle")
    for c in sun:  # exact to the declared step
        assert np.abs(table[f"tlm.{c} [1]"].to_numpy() - np.array([r[c] for r in sent])).max() <= 0.0005 + 1e-12
    r = CliRunner().invoke(app, ["downlink", "report", str(outboxes["noisy"]), "--bundle", str(zdict_dir)])
    assert r.exit_code == 0 and "Prefix codes not used" in r.output and "tlm.CSS_SUN_X" in r.output, r.output
