"""Hostile ground input into the ledger's ingest: it never crashes, never drops silently.

Generated decoded tables (command and update events with any JSON detail, huge integers,
non-finite times, text where numbers go, nesting past any parser's depth), damaged packets of
a real outbox, and hostile Parquet tables: every command event is a row or counted by reason,
every decoded row is in the ledger or counted, a table of the wrong types is refused whole
with the column named, and ingesting again changes nothing.
"""

from __future__ import annotations

import itertools
import json
import random
import re

import polars as pl
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipeline.ops.db import LedgerError, url_for
from pipeline.ops.ingest import Tables, ingest, ingest_tables
from pipeline.ops.ledger import Ledger

EVENT_SCHEMA = {"time [s]": pl.Float64, "kind": pl.String, "detail": pl.String, "apid": pl.Int64,
                "seq": pl.Int64, "onboard clock [s]": pl.Float64, "run": pl.Int64}


_LAYOUTS = itertools.count(1)


def _decisions(layout_id: int = 7) -> pl.DataFrame:
    return pl.DataFrame({
        "cycle": [0, 1, 2], "time [s]": [10.0, 20.0, 30.0], "layout_id": [layout_id] * 3, "run": [0, 0, 0],
        "action": ["drift", "charge", "drift"], "authority": ["recommend"] * 3,
        "approval": ["pending"] * 3, "problems": [[], [], []],
        "prob.drift [1]": [0.5, 0.2, 0.9]}, schema_overrides={"problems": pl.List(pl.String)})


json_values = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=20),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=12)
command_details = st.fixed_dictionaries({}, optional={
    "cycle": st.integers() | st.text(max_size=5) | st.floats() | st.booleans(),
    "action": st.text(max_size=80) | st.integers() | st.none(),
    "approved_by": st.text(max_size=10) | st.integers(),
    "decided_s": st.floats() | st.integers() | st.text(max_size=5),
    "kind": st.sampled_from(["config", "policy"]),
    "version": st.integers() | st.floats() | st.text(max_size=4),
})
details = st.one_of(
    command_details.map(lambda d: json.dumps(d)),
    json_values.map(lambda v: json.dumps(v)),
    st.text(max_size=30),  # not JSON
    st.integers(200, 5000).map(lambda n: "[" * n + "]" * n),  # deeper than any parser's stack
)
events = st.lists(st.tuples(
    st.floats() | st.none(),
    st.sampled_from(["command", "start", "update_accepted", "update_rejected", "update_confirmed",
                     "update_rolled_back", "health", ""]),
    details,
    st.sampled_from([0, 1, None]),
), max_size=25)


def _table(rows) -> pl.DataFrame:
    return pl.DataFrame([(t, k, d, 0x110, i, None, r) for i, (t, k, d, r) in enumerate(rows)],
                        schema=EVENT_SCHEMA, orient="row")


@pytest.fixture(scope="module")
def shared(tmp_path_factory):
    """One ledger for every example (each example its own layout id, so its own keys)."""
    ledger = Ledger(url_for(tmp_path_factory.mktemp("ledger")))
    yield ledger
    ledger.close()


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(rows=events, gaps=st.lists(json_values | st.fixed_dictionaries({
    "apid": st.integers(), "stream": st.text(max_size=40) | st.integers(), "after_seq": st.integers(0, 9),
    "before_seq": st.integers(0, 9), "missing": st.integers(), "after_time_s": st.floats(),
    "before_time_s": st.floats() | st.integers()}), max_size=5))
def test_hostile_events_and_gaps_never_crash_and_are_counted(shared, rows, gaps):
    ledger = shared
    tables = Tables(_decisions(next(_LAYOUTS)), _table(rows), gaps, {})
    first = ingest_tables(ledger.engine, tables, "hostile", 5)
    commands = sum(1 for _, k, _, _ in rows if k == "command")
    refused_commands = sum(n for why, n in first.refused.items() if why.startswith("command event"))
    assert first.commands_read + refused_commands == commands, first.refused
    bad_gaps = sum(n for why, n in first.refused.items() if why.startswith("gap entry"))
    not_gaps = sum(not isinstance(g, dict) or not isinstance(g.get("stream"), str) for g in gaps)
    assert not_gaps <= bad_gaps and first.gaps_new + bad_gaps <= len(gaps)
    assert first.decisions_new == 3 and first.unkeyed == 0
    again = ingest_tables(ledger.engine, tables, "hostile", 5)
    assert not again.changed and again.refused == first.refused  # idempotent, same counts


def test_every_command_reason_is_named(tmp_path):
    ledger = Ledger(url_for(tmp_path))
    rows = [(10.0, "command", json.dumps({"cycle": 2**70, "action": "drift"}), 0),
            (10.0, "command", json.dumps({"cycle": 1, "action": ""}), 0),
            (float("inf"), "command", json.dumps({"cycle": 1, "action": "drift"}), 0),
            (10.0, "command", "[" * 3000 + "]" * 3000, 0),
            (10.0, "command", json.dumps({"cycle": 1, "action": "drift"}), 0),
            (10.0, "command", json.dumps({"cycle": 2, "action": "drift", "approved_by": 2**70}), 0),
            (10.0, "start", "[" * 3000 + "]" * 3000, 0),  # a start names the run's bundle
            (10.0, "update_accepted", json.dumps({"kind": "config", "version": 10**30}), 0)]
    try:
        r = ingest_tables(ledger.engine, Tables(_decisions(), _table(rows), [], {}), "named", 5)
    finally:
        ledger.close()
    assert r.commands_new == 1 and r.refused == {
        "command event: no cycle that is a 64-bit integer": 1,
        "command event: no action name (text of 1 to 64 characters)": 1,
        "command event: no finite mission time": 1,
        "command event: its detail is not a JSON object": 1,
        "command event: its approver is not a name (text)": 1,
        "config update event: no version that is a 64-bit integer": 1,
    }


@pytest.mark.parametrize("column,value", [("cycle", ["a", "b", "c"]), ("time [s]", ["x", "y", "z"]),
                                          ("layout_id", [1.5, 2.5, 3.5]), ("action", [1, 2, 3]),
                                          ("prob.drift [1]", ["p", "q", "r"])])
def test_a_parquet_table_of_the_wrong_types_is_refused_naming_the_column(tmp_path, column, value):
    bad = _decisions().with_columns(pl.Series(column, value))
    path = tmp_path / "d.parquet"
    bad.write_parquet(path)
    _table([]).write_parquet(tmp_path / "d.events.parquet")
    (tmp_path / "d.schema.json").write_text(json.dumps({"report": {"gaps": [], "lost_rows": {}}}))
    ledger = Ledger(url_for(tmp_path))
    try:
        with pytest.raises(LedgerError, match=re.escape(f"'{column}'")):
            ledger.ingest([path], 5)
    finally:
        ledger.close()


@pytest.mark.parametrize("schema", ["[1, 2]", '{"report": []}', '{"report": {"gaps": 3}}', "not json",
                                    '{"report": {"gaps": [], "lost_rows": {"sequence gap": "many"}}}'])
def test_a_hostile_schema_sidecar_is_refused_or_counted(tmp_path, schema):
    path = tmp_path / "d.parquet"
    _decisions().write_parquet(path)
    _table([]).write_parquet(tmp_path / "d.events.parquet")
    (tmp_path / "d.schema.json").write_text(schema)
    ledger = Ledger(url_for(tmp_path))
    try:
        try:
            r = ledger.ingest([path], 5)
        except LedgerError as exc:
            assert "d.parquet" in str(exc)
        else:
            assert r.refused == {"lost_rows entry of the schema JSON that is not a row count": 1}
    finally:
        ledger.close()


@settings(max_examples=8, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(seed=st.integers(0, 2**32 - 1), flips=st.integers(1, 40))
def test_damaged_packets_of_a_real_outbox_never_crash_and_every_row_is_counted(
        flown, tmp_path_factory, seed, flips):
    from pipeline.downlink.decode import decode

    rng = random.Random(seed)
    pkts = [(p.name, bytearray(p.read_bytes())) for p in sorted(flown.outbox.glob("*.pkt"))]
    for _ in range(flips):  # flipped bits, truncations, dropped packets
        if not pkts:
            break
        j = rng.randrange(len(pkts))
        name, raw = pkts[j]
        what = rng.random()
        if not raw:  # truncated to nothing earlier: only dropping it is left
            pkts.pop(j)
        elif what < 0.6:
            raw[rng.randrange(len(raw))] ^= 1 << rng.randrange(8)
        elif what < 0.8:
            del raw[rng.randrange(len(raw)):]
        else:
            pkts.pop(j)
    out = tmp_path_factory.mktemp("damaged")
    for name, raw in pkts:
        (out / name).write_bytes(bytes(raw))
    decoded = decode([out])
    ledger = Ledger(url_for(tmp_path_factory.mktemp("ledger")))
    try:
        r = ingest(ledger.engine, [out], 5)
    finally:
        ledger.close()
    assert r.decisions_read + r.unkeyed == decoded.decisions.height
    assert r.lost_rows == decoded.lost_rows()
