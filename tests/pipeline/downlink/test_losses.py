"""Nothing lost is hidden: rows not recovered per cause, runs, the write-ahead, refused records.

Each class: one lost packet of any stream (with the layout given, the meta packet is a
check, not a dependency), a damaged packet, a missing layout, a killed encoder (its open
window in the write-ahead, sent at the next start; a torn last entry), two runs decoded
together, a clock stepping back, refused records, a read-only outbox.
"""

from __future__ import annotations

import errno
import os

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flight_bundle.downlink import Encoder, codec, wire
from flight_bundle.downlink.journal import JOURNAL_FILE, read_journal
from pipeline.downlink.decode import decode
from schemas.packet import PacketConfig, build_layout
from tests.pipeline.downlink.test_decode import _record

N = 120
CONFIG = PacketConfig(max_packet_bytes=512, pass_interval_s=300.0 * 50)


def _layout(lime):
    return build_layout(CONFIG, lime.observation_spec, lime.action_spec, lime.translator_config, mission="lime")


def _records(lime, n=N, start=0):
    return [_record(i, lime.observation_spec, lime.translator_config) for i in range(start, start + n)]


@pytest.fixture(scope="module")
def outbox(lime, tmp_path_factory):
    """An outbox of N records over three windows, as (name, bytes), and its layout."""
    out = tmp_path_factory.mktemp("losses")
    layout = _layout(lime)
    enc = Encoder(CONFIG, out, layout, fsync=False)
    for r in _records(lime):
        enc.add_decision(r)
    enc.add_event({"time_s": 1.0, "kind": "health", "detail": {}})
    enc.close()
    assert not (out / JOURNAL_FILE).exists()  # a clean close leaves no write-ahead
    return _Sent((layout, [(f.name, f.read_bytes()) for f in sorted(out.glob("*.pkt"))]))


class _Sent(tuple):
    def __repr__(self) -> str:  # hypothesis prints the fixture with a failing example
        return f"<outbox of {len(self[1])} packets>"


def _rows_in(raw: bytes) -> int:
    """Rows of one decision-tier packet (its body head), 0 for another packet."""
    try:
        body = wire.tier_decompressor().decompress(raw[wire.PRIMARY_LEN + wire.SECONDARY_LEN
                                                       + wire.TIER_HEADER.size : -wire.CRC_LEN])
        return codec.BODY_HEAD.unpack_from(body)[0]
    except Exception:  # noqa: BLE001
        return 0


def test_every_row_comes_back_and_nothing_is_counted_lost(outbox):
    layout, pkts = outbox
    d = decode(packets_in=pkts)
    assert d.decisions.height == N and d.lost_rows() == {} and not d.gaps
    assert d.runs == ["."] and set(d.decisions["run"].to_list()) == {0}


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_any_one_packet_lost_with_the_layout_given_loses_exactly_its_rows(outbox, data):
    layout, pkts = outbox
    j = data.draw(st.integers(0, len(pkts) - 1), label="lost packet")
    apid = int(pkts[j][0].split("_")[1], 16)
    kept = pkts[:j] + pkts[j + 1 :]
    d = decode(packets_in=kept, layouts=[layout])
    tiers = {s.apid: f"tier {s.tier}" for s in layout.streams}
    if apid in tiers:
        lost = sum(x.rows for x in d.losses if x.stream == tiers[apid])
        assert lost == _rows_in(pkts[j][1]) > 0, d.losses
        assert {x.cause for x in d.losses} == {"sequence gap"}
        assert d.decisions.height == N  # every tier carries the cycle: its columns are null there
    else:  # meta or events: no decision row lost
        assert d.decisions.height == N and d.lost_rows() == {}
    if apid == layout.meta_apid:
        assert not d.checks  # nothing to check the layout against
    else:
        assert d.checks == [f"meta packets of layout 0x{layout.layout_id:08x} agree with the given layout"]


def test_without_meta_and_layout_the_rows_are_reported_undecodable(outbox):
    layout, pkts = outbox
    kept = [p for p in pkts if int(p[0].split("_")[1], 16) != layout.meta_apid]
    d = decode(packets_in=kept)
    assert d.decisions.height == 0
    assert d.lost_rows() == {"missing layout": N}
    (x,) = d.losses
    assert f"0x{layout.layout_id:08x}" in x.detail and "--bundle" in x.detail


def test_a_damaged_packet_is_lost_rows_of_cause_damage(outbox):
    layout, pkts = outbox
    tier0 = f"{layout.streams[0].apid:03x}"
    j = next(i for i, (n, _) in enumerate(pkts) if n.split("_")[1] == tier0)
    raw = bytearray(pkts[j][1])
    raw[-5] ^= 0x40  # the CRC no longer matches
    d = decode(packets_in=pkts[:j] + [(pkts[j][0], bytes(raw))] + pkts[j + 1 :])
    assert d.lost_rows() == {"damaged packet": _rows_in(pkts[j][1])}
    assert d.decisions["time [s]"].null_count() == _rows_in(pkts[j][1])


def test_a_meta_packet_of_another_layout_is_reported(outbox, lime):
    layout, pkts = outbox
    other = build_layout(CONFIG, lime.observation_spec, lime.action_spec, lime.translator_config,
                         mission="another bundle")
    assert other.layout_id != layout.layout_id
    d = decode(packets_in=pkts, layouts=[other])
    assert any("disagree" in c for c in d.checks) and d.decisions.height == N


def test_two_runs_decode_together_without_loss(lime, tmp_path):
    for run in ("a", "b"):  # two serve runs, two fresh outboxes: counts and cycles both start at 0
        enc = Encoder(CONFIG, tmp_path / run, _layout(lime), fsync=False)
        for r in _records(lime, 60, 0 if run == "a" else 100):
            enc.add_decision(r)
        enc.close()
    d = decode([tmp_path / "a", tmp_path / "b"])
    assert d.decisions.height == 120 and not d.gaps and d.lost_rows() == {}
    assert d.runs == [str(tmp_path / "a"), str(tmp_path / "b")]
    assert d.decisions.group_by("run").len().sort("run")["len"].to_list() == [60, 60]


def _kill(enc: Encoder) -> None:
    """What kill -9 leaves: the descriptors closed by the kernel, nothing flushed."""
    os.close(enc._journal._fd)
    enc._slots.close()


class _Kit(tuple):
    def __repr__(self) -> str:
        return "<lime layout and records>"


@pytest.fixture(scope="module")
def kit(lime):
    return _Kit((_layout(lime), _records(lime, 80)))


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(n=st.integers(1, 70), torn=st.integers(0, 40))
def test_a_killed_encoder_loses_at_most_the_torn_row_and_reports_it(kit, tmp_path_factory, n, torn):
    out = tmp_path_factory.mktemp("killed")
    layout, records = kit
    enc = Encoder(CONFIG, out, layout, fsync=False)
    for r in records[:n]:
        enc.add_decision(r)
    enc.add_event({"time_s": 5.0, "kind": "refusal", "detail": "queued, not yet sent"})
    _kill(enc)
    journal = out / JOURNAL_FILE
    before = len(read_journal(journal).rows)
    if torn:  # the kill landed inside an append: the last entry is cut
        data = journal.read_bytes()
        journal.write_bytes(data[:-torn])
    sent = {x.rows for x in decode([out]).losses if x.cause == "crash"}
    in_journal = read_journal(journal)
    assert sent and sum(sent) == len(in_journal.rows) + (1 if in_journal.torn_bytes else 0)
    # the next start sends the open window first; the new run's cycles continue after it
    enc = Encoder(CONFIG, out, layout, fsync=False)
    for r in records[:5]:
        enc.add_decision(r)
    enc.close()
    d = decode([out])
    recovered = len(in_journal.rows)
    assert before - recovered <= 1  # the declared worst case: the row being appended
    assert d.decisions.height == n - (before - recovered) + 5
    assert d.decisions["cycle"].is_unique().all()
    assert d.lost_rows() == ({"crash": 1} if in_journal.torn_bytes else {})
    kinds = d.events["kind"].to_list()
    assert "downlink_recovered" in kinds and ("refusal" in kinds or torn)


def test_a_clock_stepping_back_loses_nothing(lime, tmp_path):
    records = _records(lime, 80)
    for i, r in enumerate(records[40:]):
        r["time_s"] = 1000.0 + 300 * i  # back to an earlier window, then on
    enc = Encoder(CONFIG, tmp_path, _layout(lime), fsync=False)
    for r in records:
        enc.add_decision(r)
    enc.close()
    d = decode([tmp_path])
    assert d.decisions.height == 80 and d.lost_rows() == {} and not d.gaps


def test_refused_records_are_counted_by_reason_and_make_no_gap(lime, tmp_path):
    records = _records(lime, N)
    for i in range(10, 40, 3):
        records[i].update(action=None, action_index=None, authority=None,
                          problems=[f"EPS_BATT_V: {i}.5 V outside the valid range"])
    enc = Encoder(CONFIG, tmp_path, _layout(lime), fsync=False)
    for r in records:
        enc.add_decision(r)
    enc.close()
    d = decode([tmp_path])
    assert d.decisions.height == N and not d.gaps and d.lost_rows() == {}
    assert d.refused == [("EPS_BATT_V: # V outside the valid range", 10)]
    assert [(x.cause, x.rows) for x in d.losses] == [("refused record", 10)]


def _full(*_args, **_kw):
    raise OSError(errno.ENOSPC, "No space left on device")


def test_a_full_outbox_keeps_the_window_and_says_why(kit, tmp_path, monkeypatch):
    layout, records = kit
    enc = Encoder(CONFIG, tmp_path, layout, fsync=False)
    for r in records[:5]:
        enc.add_decision(r)
    monkeypatch.setattr("flight_bundle.downlink.journal.os.write", _full)  # the write-ahead fails
    for r in records[5:10]:
        enc.add_decision(r)  # never raises: the rows stay queued in memory
    monkeypatch.undo()
    monkeypatch.setattr("flight_bundle.downlink.encoder.os.replace", _full)  # the packets fail
    with pytest.raises(OSError, match="No space left"):
        enc.flush()  # the serve loop counts it (sink_errors) and goes on
    assert len(read_journal(tmp_path / JOURNAL_FILE).rows) == 5  # the five written before
    monkeypatch.undo()
    for r in records[10:12]:
        enc.add_decision(r)
    enc.close()  # space again: everything queued goes out
    d = decode([tmp_path])
    assert d.decisions.height == 12 and d.lost_rows() == {}
    notes = d.events.filter(d.events["kind"] == "downlink_state")["detail"].to_list()
    assert len(notes) == 1 and "write-ahead failed" in notes[0] and "No space left" in notes[0]


def test_journal_reader_never_raises_on_damage(tmp_path):
    rng = np.random.default_rng(0)
    for k in range(200):
        p = tmp_path / f"j{k}"
        head = b"DLW1" + bytes(rng.integers(0, 256, 8, dtype=np.uint8)) if k % 2 else b""
        p.write_bytes(head + bytes(rng.integers(0, 256, int(rng.integers(0, 300)), dtype=np.uint8)))
        rec = read_journal(p)
        assert rec is None or rec.torn_bytes >= 0


def test_events_are_in_the_decisions_time_base(kit, tmp_path):
    layout, records = kit
    enc = Encoder(CONFIG, tmp_path, layout, fsync=False)
    enc.add_event({"time_s": 1.7e9, "kind": "start", "detail": {}})  # before any decision
    for r in records[:10]:
        enc.add_decision(r)
        enc.add_event({"time_s": 1.7e9 + r["cycle"], "kind": "command", "detail": {}})
    enc.close()
    d = decode([tmp_path])
    ev = d.events.sort("onboard clock [s]")
    times = d.decisions["time [s]"].to_list()
    assert ev["time [s]"].to_list() == pytest.approx([times[0]] + times)  # mission time, not Unix
    assert ev["onboard clock [s]"].to_list() == [1.7e9] + [1.7e9 + i for i in range(10)]
