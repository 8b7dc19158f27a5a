"""The onboard downlink encoder: packets, sequence counts, outbox files, budget thinning."""

from __future__ import annotations

import json
import math

import pytest
import zstandard
from spacepackets.ccsds.spacepacket import SpacePacketHeader

from flight_bundle.downlink import Encoder, wire
from flight_bundle.downlink.slots import LEGACY_FILE, SLOT_FILES, StateSlots
from schemas.errors import PacketError
from schemas.packet import PacketConfig, build_layout


@pytest.fixture(scope="module")
def layout_parts(lime):
    return lime.observation_spec, lime.action_spec, lime.translator_config


def make_layout(layout_parts, config):
    obs, act, tr = layout_parts
    return build_layout(config, obs, act, tr, mission="lime")


def record(i, obs, tr, problems=()):
    """A smooth decision record at a 300 s cadence."""
    return {
        "time_s": 300.0 * i,
        "cycle": i,
        "action": "charge",
        "action_index": 1,
        "probs": {"drift": 0.25, "charge": 0.7, "desaturate": 0.05},
        "authority": "recommend",
        "approval": "pending",
        "observation": {n: math.sin(i / 40 + j) for j, n in enumerate(obs.names)},
        "telemetry": {c.column: 50 * math.cos(i / 30 + j) for j, c in enumerate(tr.columns)},
        "problems": list(problems),
    }


def packets(outbox):
    return sorted(outbox.glob("*.pkt"))


def test_packets_are_ccsds_with_crc_and_fit_the_maximum(tmp_path, layout_parts):
    config = PacketConfig(max_packet_bytes=300)
    enc = Encoder(config, tmp_path, make_layout(layout_parts, config), fsync=False)
    for i in range(100):
        enc.add_decision(record(i, layout_parts[0], layout_parts[2]))
    enc.flush()
    files = packets(tmp_path)
    assert len(files) > 5
    for f in files:
        data = f.read_bytes()
        assert len(data) <= 300
        head = SpacePacketHeader.unpack(data)
        assert head.sec_header_flag and head.packet_len == len(data)
        assert wire.crc16(data[:-2]) == int.from_bytes(data[-2:], "big")
        assert f"_{head.apid:03x}_{head.seq_count:05d}" in f.name
    assert not list(tmp_path.glob(".tmp-*"))  # atomic: no temporary file left behind


def test_restart_continues_sequence_counts(tmp_path, layout_parts):
    config = PacketConfig()
    layout = make_layout(layout_parts, config)
    enc = Encoder(config, tmp_path, layout, fsync=False)
    enc.add_decision(record(0, layout_parts[0], layout_parts[2]))
    enc.flush()
    before = enc.sequence_counts
    again = Encoder(config, tmp_path, layout, fsync=False)
    assert again.sequence_counts[layout.meta_apid] > before[layout.meta_apid]
    assert again.sequence_counts[layout.streams[0].apid] == before[layout.streams[0].apid]
    names = [f.name for f in packets(tmp_path)]
    assert len(names) == len(set(names))


def test_sequence_count_wraps_at_14_bits(tmp_path, layout_parts):
    config = PacketConfig()
    layout = make_layout(layout_parts, config)
    apid = layout.streams[0].apid
    (tmp_path / LEGACY_FILE).write_text(json.dumps({"seq": {str(apid): 16383}, "files": 0}))
    enc = Encoder(config, tmp_path, layout, fsync=False)
    for i in range(2):
        enc.add_decision(record(i, layout_parts[0], layout_parts[2]))
        enc.flush()
    seqs = [SpacePacketHeader.unpack(f.read_bytes()).seq_count
            for f in packets(tmp_path) if f"_{apid:03x}_" in f.name]
    assert seqs == [16383, 0]
    # the previous release's state file was read once: the slots carry the counts from here on
    assert Encoder(config, tmp_path, layout, fsync=False).sequence_counts[apid] == 1


def test_state_slots_alternate_and_the_newest_wins(tmp_path):
    slots = StateSlots(tmp_path, fsync=False)
    assert slots.load() == {"seq": {}, "files": 0}
    for files in (1, 2, 3):
        slots.save({"seq": {"256": files * 10}, "files": files})
    slots.close()
    assert all((tmp_path / name).exists() for name in SLOT_FILES)
    again = StateSlots(tmp_path, fsync=False)
    assert again.load() == {"seq": {"256": 30}, "files": 3}
    assert again.notes == []
    again.save({"seq": {"256": 40}, "files": 4})  # over the older slot: the newest stays
    again.close()
    assert StateSlots(tmp_path).load()["files"] == 4


def newest_slot(outbox):
    return max((outbox / name for name in SLOT_FILES),
               key=lambda p: json.loads(p.read_bytes().rsplit(b"\n", 2)[0])["gen"])


def test_damaged_newest_slot_resumes_without_reusing_a_count(tmp_path, layout_parts):
    config = PacketConfig()
    layout = make_layout(layout_parts, config)
    enc = Encoder(config, tmp_path, layout, fsync=False)
    for i in range(3):
        enc.add_decision(record(i, layout_parts[0], layout_parts[2]))
        enc.flush()
    enc.close()
    before = enc.sequence_counts
    slot = newest_slot(tmp_path)
    slot.write_bytes(slot.read_bytes()[:-7])  # torn after its packets were written
    again = Encoder(config, tmp_path, layout, fsync=False)
    # the older slot is one window behind; the packets still in the outbox move it past them
    after = again.sequence_counts
    assert after[layout.meta_apid] > before[layout.meta_apid]  # its layout announced again
    assert {a: c for a, c in after.items() if a != layout.meta_apid} == {
        a: c for a, c in before.items() if a != layout.meta_apid}
    again.add_decision(record(3, layout_parts[0], layout_parts[2]))
    again.flush()
    names = [f.name for f in packets(tmp_path)]
    heads = [SpacePacketHeader.unpack(f.read_bytes()) for f in packets(tmp_path)]
    assert len(set(names)) == len(names)
    assert len({(h.apid, h.seq_count) for h in heads}) == len(heads)
    events = [f for f in packets(tmp_path) if f"_{layout.events_apid:03x}_" in f.name]
    text = zstandard.ZstdDecompressor().decompress(events[-1].read_bytes()[wire.OVERHEAD - 1 : -2])
    assert b"downlink_state" in text and b"no CRC line" in text and b"resumed from" in text
    # the ground's report lists it among the onboard events
    from rich.console import Console

    from pipeline.cli.downlink import _events_table
    from pipeline.downlink.decode import decode

    console = Console(width=400, record=True)
    console.print(_events_table(decode([tmp_path]).events))
    report = console.export_text()
    assert "Onboard events (downlink_state 1)" in report and "resumed from .downlink-state." in report


def test_every_slot_damaged_is_refused_by_name(tmp_path, layout_parts):
    config = PacketConfig()
    for name in SLOT_FILES:
        (tmp_path / name).write_bytes(b'{"seq": {}, "files": 0, "gen": 1}\n00000000\n')
    with pytest.raises(PacketError, match="downlink state is damaged.*CRC mismatch"):
        Encoder(config, tmp_path, make_layout(layout_parts, config), fsync=False)


def test_damaged_state_file_is_refused_by_name(tmp_path, layout_parts):
    config = PacketConfig()
    (tmp_path / LEGACY_FILE).write_text("{not json")
    with pytest.raises(PacketError, match="downlink state is damaged"):
        Encoder(config, tmp_path, make_layout(layout_parts, config), fsync=False)


def test_budget_thins_lowest_tier_first_and_says_so(tmp_path, layout_parts):
    full = PacketConfig(byte_budget_per_pass=10**6)
    enc = Encoder(full, tmp_path / "full", make_layout(layout_parts, full), fsync=False)
    for i in range(60):
        enc.add_decision(record(i, layout_parts[0], layout_parts[2]))
    needed = enc.flush().bytes
    tier2 = sum(f.stat().st_size for f in packets(tmp_path / "full") if "_102_" in f.name)
    # Thinning tier 2 can fit this: thinned telemetry makes the observation tier's residuals
    # larger, so thinning all of tier 2 saves only part of its bytes (on lime ~1/5).
    tight = PacketConfig(byte_budget_per_pass=needed - tier2 // 8)
    layout = make_layout(layout_parts, tight)
    enc = Encoder(tight, tmp_path / "tight", layout, fsync=False)
    for i in range(60):
        enc.add_decision(record(i, layout_parts[0], layout_parts[2]))
    report = enc.flush()
    tiers = {s.tier: s.apid for s in layout.streams}
    assert report.thin_k[tiers[2]] > 1
    assert report.thin_k[tiers[0]] == 1 and report.thin_k[tiers[1]] == 1
    assert report.bytes <= tight.byte_budget_per_pass
    # the tier-2 packets say k in their header
    for f in packets(tmp_path / "tight"):
        data = f.read_bytes()
        if SpacePacketHeader.unpack(data).apid == tiers[2]:
            start = wire.PRIMARY_LEN + wire.SECONDARY_LEN
            _, k, first, n = wire.TIER_HEADER.unpack_from(data, start)
            assert (k, first, n) == (report.thin_k[tiers[2]], 0, 60)


def test_window_flushes_at_pass_boundary(tmp_path, layout_parts):
    config = PacketConfig(pass_interval_s=3000.0)
    enc = Encoder(config, tmp_path, make_layout(layout_parts, config), fsync=False)
    for i in range(25):  # 300 s cadence: windows of 10 records
        enc.add_decision(record(i, layout_parts[0], layout_parts[2]))
    assert [r.records for r in enc.reports] == [10, 10]


def test_a_hostile_record_does_not_stop_the_encoder(tmp_path, layout_parts):
    config = PacketConfig()
    enc = Encoder(config, tmp_path, make_layout(layout_parts, config), fsync=False)
    rec = record(0, layout_parts[0], layout_parts[2], problems=["x" * 5000] * 40)
    rec["telemetry"] = {"RW1_SPEED": "fast", "EPS_BATT_V": float("nan")}
    rec["time_s"] = None
    enc.add_decision(rec)
    enc.add_event({"time_s": 0.0, "kind": "error", "detail": {"text": "y" * 10000}})
    report = enc.flush()
    assert report.records == 1
    assert all(f.stat().st_size <= config.max_packet_bytes for f in packets(tmp_path))


def test_restart_continues_cycle_numbers_so_no_record_is_dropped(tmp_path, layout_parts):
    # The runtime's cycle count restarts at 0 after a reboot; the ground de-duplicates on cycle,
    # so the encoder must carry the count on or the second session's records would vanish.
    from pipeline.downlink.decode import decode

    config = PacketConfig()
    layout = make_layout(layout_parts, config)
    for session in range(2):
        enc = Encoder(config, tmp_path, layout, fsync=False)
        for i in range(20):
            rec = record(i, layout_parts[0], layout_parts[2])
            rec["time_s"] = 300.0 * (i + 20 * session)
            enc.add_decision(rec)
        enc.close()
    table = decode([tmp_path]).decisions
    assert table.height == 40
    assert sorted(table["cycle"].to_list()) == list(range(40))
