"""Runs told apart by the run id every packet carries, and one time base with UTC alongside.

Separate runs decode together without loss however their packets arrive (two outboxes, one
folder, one concatenated stream, shuffled); a restart on the same outbox stays one run; a
write-ahead is counted for the run its outbox names; and every ground table gives mission time
with UTC beside it when the layout carries the epoch, leap seconds included.
"""

from __future__ import annotations

import random
from datetime import UTC, datetime, timedelta

import polars as pl
import pytest

from flight_bundle.downlink import Encoder
from pipeline.downlink.decode import decode
from pipeline.downlink.timebase import UTC_COLUMN, utc_text, with_utc
from tests.pipeline.downlink.test_losses import CONFIG, _kill, _layout, _records

EPOCH = "2026-03-20T12:00:00+00:00"


def _run(lime, out, n, start=0, run_id=None, close=True, epoch=None):
    layout = _layout(lime)
    if epoch is not None:
        layout = layout.model_copy(update={"epoch_utc": epoch})
    enc = Encoder(CONFIG, out, layout, fsync=False, run_id=run_id)
    for r in _records(lime, n, start):
        enc.add_decision(r)
    if close:
        enc.close()
    return enc


def _packets(*dirs):
    return [(f"{d}/{f.name}", f.read_bytes()) for d in dirs for f in sorted(d.glob("*.pkt"))]


@pytest.mark.parametrize("how", ["one folder", "one stream", "shuffled"])
def test_two_runs_mixed_together_decode_as_two_runs_without_loss(lime, tmp_path, how):
    a = _run(lime, tmp_path / "a", 60)
    b = _run(lime, tmp_path / "b", 45)  # cycles and counts both start at 0 again
    assert a.run_id != b.run_id
    pkts = _packets(tmp_path / "a", tmp_path / "b")
    if how == "one folder":  # copied into one folder (file names collide: renamed)
        pkts = [(f"pass/{i:04d}.pkt", raw) for i, (_, raw) in enumerate(pkts)]
    elif how == "one stream":  # as a ground station receives them: back to back
        pkts = [("pass.bin", b"".join(raw for _, raw in pkts))]
    else:
        random.Random(7).shuffle(pkts)
        pkts = [(f"pass/{i:04d}.pkt", raw) for i, (_, raw) in enumerate(pkts)]
    d = decode(packets_in=pkts)
    assert d.decisions.height == 105 and not d.gaps and d.lost_rows() == {}, d.report()
    assert sorted(d.run_ids) == sorted([a.run_id, b.run_id])
    per_run = dict(d.decisions.group_by("run").len().iter_rows())
    assert sorted(per_run.values()) == [45, 60]
    assert per_run[d.run_ids.index(a.run_id)] == 60


def test_a_restart_on_the_same_outbox_continues_the_run(lime, tmp_path):
    first = _run(lime, tmp_path / "o", 30)
    second = _run(lime, tmp_path / "o", 30, run_id=12345)  # a given id is for new outboxes only
    assert second.run_id == first.run_id
    d = decode([tmp_path / "o"])
    assert d.run_ids == [first.run_id] and d.decisions.height == 60 and d.lost_rows() == {}
    assert sorted(d.decisions["cycle"].to_list()) == list(range(60))  # continued, not re-used


def test_an_outbox_whose_state_was_lost_starts_a_new_run_beside_the_old(lime, tmp_path):
    out = tmp_path / "o"
    old = _run(lime, out, 40)
    for slot in out.glob(".downlink-state.*"):
        slot.unlink()  # the state is gone: cycles restart at 0, so this is another run
    new = _run(lime, out, 25)
    assert new.run_id != old.run_id
    d = decode([out])
    assert d.decisions.height == 65 and d.lost_rows() == {} and len(d.run_ids) == 2


def test_a_write_ahead_counts_for_the_run_its_outbox_names(lime, tmp_path):
    _run(lime, tmp_path / "a", 30)
    killed = _run(lime, tmp_path / "b", 17, close=False)
    _kill(killed)
    d = decode([tmp_path / "a", tmp_path / "b"])
    (crash,) = [x for x in d.losses if x.cause == "crash"]
    assert crash.rows == 17 and d.run_ids[crash.run] == killed.run_id
    assert len(d.run_ids) == 2


def test_decision_and_event_tables_give_utc_beside_mission_time(lime, tmp_path):
    enc = _run(lime, tmp_path / "o", 20, close=False, epoch=EPOCH)
    enc.add_event({"time_s": 1.7e9, "kind": "health", "detail": {}})  # a host's Unix stamp
    enc.close()
    d = decode([tmp_path / "o"])
    cols = d.decisions.columns
    assert cols[cols.index("time [s]") + 1] == UTC_COLUMN
    epoch = datetime.fromisoformat(EPOCH)
    for t, utc in d.decisions.select("time [s]", UTC_COLUMN).iter_rows():
        assert abs((utc - epoch).total_seconds() - t) < 1e-6
    ev = d.events.filter(pl.col("kind") == "health")
    (t, utc, clock) = ev.select("time [s]", UTC_COLUMN, "onboard clock [s]").row(0)
    assert clock == 1.7e9 and abs((utc - epoch).total_seconds() - t) < 1e-6  # mission time, not Unix


def test_without_an_epoch_the_utc_column_is_null(lime, tmp_path):
    _run(lime, tmp_path / "o", 10)
    d = decode([tmp_path / "o"])
    assert d.decisions[UTC_COLUMN].null_count() == d.decisions.height == 10


def test_utc_counts_the_leap_seconds_inserted_after_the_epoch():
    epoch = "2016-12-31T23:59:00+00:00"  # a leap second at the end of 2016
    df = with_utc(pl.DataFrame({"time [s]": [30.0, 59.5, 61.0, 121.0, None, float("nan")]}), epoch)
    got = df[UTC_COLUMN].to_list()
    start = datetime(2016, 12, 31, 23, 59, tzinfo=UTC)
    assert got[0] == start + timedelta(seconds=30)
    assert got[1] == start + timedelta(seconds=59.5)
    assert got[2] == datetime(2017, 1, 1, tzinfo=UTC)  # 60 s of UTC took 61 s of mission time
    assert got[3] == datetime(2017, 1, 1, 0, 1, tzinfo=UTC)
    assert got[4] is None and got[5] is None
    assert utc_text(121.0, epoch) == "2017-01-01T00:01:00.000000Z"
    assert utc_text(1.0, None) == "-"


def test_the_bundle_carries_the_missions_epoch_to_the_layout(lime):
    from pipeline.downlink.decode import packet_config_for
    from schemas.packet import build_layout

    config = packet_config_for(lime)
    layout = build_layout(config, lime.observation_spec, lime.action_spec, lime.translator_config)
    assert datetime.fromisoformat(layout.epoch_utc) == lime.orbit.epoch_utc.replace(
        tzinfo=lime.orbit.epoch_utc.tzinfo or UTC)


def test_an_epoch_without_its_utc_offset_is_refused(lime):
    from schemas.packet import PacketConfig

    with pytest.raises(ValueError, match="UTC offset"):
        PacketConfig(epoch_utc="2026-01-01T00:00:00")


def test_the_report_lists_runs_by_id_and_times_in_utc(lime, tmp_path):
    from typer.testing import CliRunner

    from pipeline.cli.app import app

    enc = _run(lime, tmp_path / "o", 10, close=False, epoch=EPOCH)
    enc.add_event({"time_s": 1.7e9, "kind": "swap", "detail": {}})
    enc.close()
    layout = tmp_path / "layout.json"
    layout.write_text(enc.layout.canonical_json())
    r = CliRunner().invoke(app, ["downlink", "report", str(tmp_path / "o"), "--layout", str(layout)],
                           terminal_width=250)
    assert r.exit_code == 0, r.output
    assert f"0x{enc.run_id:08x}" in r.output and "2026-03-20T12:" in r.output, r.output
