"""Hostile telemetry: every record is decided or refused and counted by reason, nothing crashes.

Classes covered, each with generated inputs: deep nesting, huge and non-finite numbers,
over-long records, non-UTF-8 bytes, byte-order marks, CSV syntax (unbalanced quotes, cells over
the csv field limit, misaligned rows), duplicated and unit-less header columns, unit spellings,
records without a valid time, TCP lines without an end, UDP datagrams the kernel drops.
"""

from __future__ import annotations

import csv
import json
import math
import re
import socket
import subprocess
import sys
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flight_bundle import load_bundle
from flight_bundle.records import (
    MAX_JSON_DEPTH,
    MAX_RECORD_BYTES,
    REASONS,
    HeaderUnits,
    RefusedRecordError,
    csv_records,
    file_records,
    parse_json_record,
)
from flight_bundle.runtime import Runtime
from flight_bundle.serve import _parse
from flight_bundle.sink import JsonLinesSink
from flight_bundle.unit_book import UnitBook
from tests.flight_bundle.test_serve import _serve_thread, free_port, read_jsonl
from tests.flight_bundle.test_translator import good_record

UNITS = {"TIME_S": "s", "ADCS_EST_ROLL": "deg", "ADCS_EST_PITCH": "deg", "ADCS_EST_YAW": "deg",
         "ADCS_RATE_X": "deg/s", "ADCS_RATE_Y": "deg/s", "ADCS_RATE_Z": "deg/s",
         "GPS_POS_X": "km", "GPS_POS_Y": "km", "GPS_POS_Z": "km", "GPS_VEL_X": "km/s",
         "GPS_VEL_Y": "km/s", "GPS_VEL_Z": "km/s", "RW1_SPEED": "rpm", "RW2_SPEED": "rpm",
         "RW3_SPEED": "rpm", "EPS_BATT_V": "V", "EPS_BATT_I": "mA"}


class ListSink:
    def __init__(self):
        self.decisions, self.events = [], []

    def decision(self, record):
        self.decisions.append(record)

    def event(self, record):
        self.events.append(record)

    def close(self):
        pass


@pytest.fixture(scope="module")
def bundle(built):
    return load_bundle(built.directory)


def runtime_of(bundle):
    return Runtime(bundle, ListSink(), clock=lambda: 1.7e9)  # a Unix time, never a record's


def assert_accounted(rt):
    s = rt.stats
    assert s.cycles == s.recommendations + s.refused
    assert s.refused == sum(s.refused_by_reason.values())
    assert len(rt.sink.decisions) == s.cycles


def refused_as(reason, fn, *args):
    with pytest.raises(RefusedRecordError) as info:
        fn(*args)
    assert info.value.reason == reason, str(info.value)
    assert reason in REASONS
    return str(info.value)


json_values = st.recursive(
    st.none() | st.booleans() | st.floats(allow_nan=False) | st.integers() | st.text(max_size=8),
    lambda kids: st.lists(kids, max_size=3) | st.dictionaries(st.text(max_size=4), kids, max_size=3),
    max_leaves=10,
)


# -- JSON ------------------------------------------------------------------------------------

@pytest.mark.parametrize("opener,closer", [("[", "]"), ('{"a":', "}")])
@given(depth=st.integers(MAX_JSON_DEPTH + 1, 50_000), as_bytes=st.booleans())
@settings(max_examples=20, deadline=None)
def test_deep_nesting_is_refused_without_recursion(opener, closer, depth, as_bytes):
    text = opener * depth + "1" + closer * depth
    if len(text) > MAX_RECORD_BYTES:
        refused_as("too_large", parse_json_record, text.encode() if as_bytes else text)
    else:
        refused_as("too_deep", parse_json_record, text.encode() if as_bytes else text)
    wrapped = '{"TIME_S": 1, "x": ' + "[" * depth + "]" * depth + "}"
    with pytest.raises(RefusedRecordError):
        parse_json_record(wrapped[:MAX_RECORD_BYTES])


def test_brackets_inside_strings_do_not_count_as_nesting():
    rec = parse_json_record(json.dumps({"TIME_S": 1.0, "note": "[[[[{{{{" * 20 + '\\"]]'}))
    assert rec["TIME_S"] == 1.0


@given(key=st.sampled_from(["TIME_S", "RW1_SPEED", "UNUSED", "units"]),
       digits=st.integers(309, 4300), sign=st.sampled_from(["", "-"]))
@settings(max_examples=30, deadline=None)
def test_a_huge_integer_in_any_key_is_refused_by_name(key, digits, sign):
    rec = {k: v for k, v in good_record().items() if k != key}
    text = json.dumps(rec)[:-1] + f', "{key}": {sign}{"9" * digits}}}'
    message = refused_as("non_finite", parse_json_record, text)
    assert repr(key) in message


@pytest.mark.parametrize("literal", ["NaN", "Infinity", "-Infinity", "1e999", "-2.5e400"])
def test_non_finite_numbers_are_refused_by_name(literal):
    rec = {k: v for k, v in good_record().items() if k != "EPS_BATT_V"}
    text = json.dumps(rec)[:-1] + f', "EPS_BATT_V": {literal}}}'
    message = refused_as("non_finite", parse_json_record, text)
    assert "not finite" in message


finite_values = st.recursive(
    st.none() | st.booleans() | st.floats(allow_nan=False, allow_infinity=False)
    | st.integers(-10**30, 10**30) | st.text(max_size=8),
    lambda kids: st.lists(kids, max_size=3) | st.dictionaries(st.text(max_size=4), kids, max_size=3),
    max_leaves=10,
)


@given(rec=st.dictionaries(st.text(max_size=4), finite_values, max_size=6),
       dup=st.sampled_from(["TIME_S", "RW1_SPEED", "units", ""]),
       sep=st.sampled_from([(",", ":"), (", ", ": "), (" ,", " :"), (",\t", "\t:\n")]),
       nested=st.booleans())
@settings(max_examples=150, deadline=None)
def test_a_key_named_twice_is_refused_by_name_and_only_then(rec, dup, sep, nested):
    text = json.dumps(rec, separators=sep)
    assert parse_json_record(text) == rec  # no false refusal
    body = json.dumps({dup: 1.0}, separators=sep)[1:-1]
    twice = text[:-1] + (sep[0] if rec else "") + body + sep[0] + body + "}"
    if nested:
        twice = '{"TIME_S": 1.0, "units": ' + twice + "}"
    message = refused_as("duplicate_key", parse_json_record, twice)
    assert repr(dup) in message


@given(st.binary(max_size=300))
@settings(max_examples=300, deadline=None)
def test_any_bytes_parse_or_are_refused_by_reason(data):
    try:
        rec = parse_json_record(data)
    except RefusedRecordError as exc:
        assert exc.reason in REASONS
    else:
        assert isinstance(rec, dict)


def test_size_limit_bom_and_utf8_on_datagrams():
    refused_as("too_large", parse_json_record, b" " * (MAX_RECORD_BYTES + 1))
    assert parse_json_record(b"\xef\xbb\xbf" + json.dumps(good_record()).encode())["TIME_S"] == 600
    refused_as("not_utf8", parse_json_record, b'{"TIME_S": "\xff"}')


# -- the cycle: records in == decisions + refusals by reason ---------------------------------



def hostile_datagram(draw_rec, change, kind):
    rec = dict(draw_rec)
    if kind == "nest":
        return ("[" * 3000 + "]" * 3000).encode()
    if kind == "huge":
        return (json.dumps(rec)[:-1] + ', "X": ' + "7" * 400 + "}").encode()
    if kind == "nan":
        return json.dumps(rec | {"TIME_S": float("nan")}).encode()
    if kind == "utf8":
        return json.dumps(rec).encode()[:-2] + b"\xc3\x28}"
    if kind == "long":
        return json.dumps(rec | {"pad": "x" * MAX_RECORD_BYTES}).encode()
    if kind == "value":
        return json.dumps(rec | change, allow_nan=True).encode()
    return json.dumps(rec).encode()


@given(
    stream=st.lists(
        st.tuples(st.sampled_from(["good", "nest", "huge", "nan", "utf8", "long", "value"]),
                  st.dictionaries(st.sampled_from(sorted(good_record()) + ["units", "Z"]),
                                  json_values, max_size=3)),
        min_size=1, max_size=25),
)
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
def test_no_datagram_escapes_the_count(bundle, stream):
    rt = runtime_of(bundle)
    good = 0
    for i, (kind, change) in enumerate(stream):
        rec = good_record() | {"TIME_S": 60.0 * i}
        good += kind == "good"
        rt.cycle(_parse(hostile_datagram(rec, change, kind)))
    assert_accounted(rt)
    assert rt.stats.recommendations >= good
    assert rt.stats.internal_errors == 0
    for d in rt.sink.decisions:  # mission time only, never the wall clock
        assert d["time_s"] < 1e6
    health = rt.health()
    assert health["refused_by_reason"] == rt.stats.refused_by_reason


def test_a_record_without_a_valid_time_is_stamped_with_mission_time(bundle):
    rt = runtime_of(bundle)
    rt.cycle(good_record() | {"TIME_S": 1200.0})
    for bad in (float("nan"), float("inf"), "soon"):
        out = rt.cycle(good_record() | {"TIME_S": bad})
        assert out.decision["action"] is None and out.decision["time_s"] == 1200.0
        assert "no valid record time" in out.decision["problems"][-1]
    missing = good_record()
    del missing["TIME_S"]
    assert rt.cycle(missing).decision["time_s"] == 1200.0
    assert rt.stats.refused_by_reason == {"non_finite": 2, "not_a_number": 1, "missing_column": 1}
    first = runtime_of(bundle).cycle(_parse(b"{broken"))
    assert first.decision["time_s"] == 0.0  # before any valid time: mission time zero


def test_refusal_events_are_downlinked_by_reason(bundle):
    rt = runtime_of(bundle)
    for _ in range(10):
        rt.cycle(_parse(b"[" * 100 + b"]" * 100))
    events = [e["detail"] for e in rt.sink.events if e["kind"] == "input_refused"]
    assert [(e["reason"], e["count"]) for e in events] == [("too_deep", 1), ("too_deep", 10)]
    health = [e["detail"] for e in rt.sink.events if e["kind"] == "health"][-1]
    assert health["refused_by_reason"] == {"too_deep": 10}


# -- CSV -------------------------------------------------------------------------------------

def csv_header(units=UNITS, bom=False, names=None):
    names = names or list(good_record())
    cells = [f"{n} [{units[n]}]" if n in units else n for n in names]
    return ("\ufeff" if bom else "") + ",".join(cells) + "\n"


def csv_row(i, names=None):
    rec = good_record() | {"TIME_S": 60.0 * i, "RW1_SPEED": float(i)}
    return ",".join(repr(float(rec[n])) for n in (names or list(rec))) + "\n"


BAD_LINES = {
    "csv_syntax": lambda i: csv_row(i)[:-1] + ',"unbalanced\n',
    "quote_mid": lambda i: '"' + csv_row(i)[:-1] + "\n",
    "too_large": lambda i: "1," * (MAX_RECORD_BYTES // 2 + 10) + "\n",
    "field_limit": lambda i: '"' + "9" * (csv.field_size_limit() + 10) + '"\n',
    "not_utf8": lambda i: b"600.0,\xff\xfe,\xc3(\n",
    "csv_misaligned": lambda i: csv_row(i)[:-1] + ",1\n",
}


@given(plan=st.lists(st.sampled_from(["good"] * 3 + sorted(BAD_LINES)), min_size=1, max_size=30),
       bom=st.booleans(), crlf=st.booleans())
@settings(max_examples=60, deadline=None)
def test_a_bad_csv_line_is_refused_alone(tmp_path_factory, plan, bom, crlf):
    path = tmp_path_factory.mktemp("csv") / "t.csv"
    chunks = [csv_header(bom=bom).encode()]
    for i, kind in enumerate(plan):
        line = csv_row(i) if kind == "good" else BAD_LINES[kind](i)
        line = line if isinstance(line, bytes) else line.encode()
        chunks.append(line.replace(b"\n", b"\r\n") if crlf else line)
    path.write_bytes(b"".join(chunks))
    out = list(file_records(path))
    assert len(out) == len(plan)  # one outcome per line, nothing swallowed
    for lineno, (kind, rec) in enumerate(zip(plan, out, strict=True), start=2):
        if kind == "good":
            assert isinstance(rec, dict) and float(rec["RW1_SPEED"]) == lineno - 2
            assert "TIME_S" in rec and rec["units"]["TIME_S"] == "s"  # no BOM in the name
        else:
            assert isinstance(rec, RefusedRecordError), kind
            assert f"line {lineno}" in str(rec) and rec.reason in REASONS


@given(data=st.lists(st.binary(max_size=60) | st.sampled_from(
           [b"\xef\xbb\xbf", b'"', b"[[[[", b"\r", b",,,", b"NaN", b"9" * 400]), max_size=40),
       suffix=st.sampled_from([".csv", ".jsonl"]))
@settings(max_examples=150, deadline=None)
def test_any_file_yields_one_outcome_per_line_and_never_raises(tmp_path_factory, data, suffix):
    path = tmp_path_factory.mktemp("any") / f"t{suffix}"
    path.write_bytes(b"".join(data))
    lines = path.read_bytes().split(b"\n")
    out = list(file_records(path))
    assert all(isinstance(r, dict) or getattr(r, "reason", None) in REASONS for r in out)
    assert len(out) <= len(lines)
    for refusal in (r for r in out if not isinstance(r, dict)):  # each names its line
        where = re.search(r"(?:line |\.(?:csv|jsonl):)(\d+)", str(refusal))
        assert where and 1 <= int(where.group(1)) <= len(lines), str(refusal)


def test_duplicated_column_refuses_that_column_not_the_file(bundle, tmp_path):
    names = list(good_record()) + ["SPARE", "SPARE"]
    path = tmp_path / "t.csv"
    rows = [",".join(csv_row(i).strip().split(",") + ["1", "2"]) + "\n" for i in range(5)]
    path.write_text(csv_header(names=names) + "".join(rows))
    notes = []
    out = list(file_records(path, on_header=notes.append))
    assert notes == [{"SPARE": "column 'SPARE' is named twice (cells [23, 24]); column refused"}]
    rt = runtime_of(bundle)
    for rec in out:
        rt.cycle(rec)
    assert rt.stats.recommendations == 5
    used = list(good_record()) + ["RW1_SPEED"]
    path.write_text(csv_header(names=used) + "".join(csv_row(i)[:-1] + ",1\n" for i in range(3)))
    rt = runtime_of(bundle)
    for rec in file_records(path):
        rt.cycle(rec)
    assert rt.stats.refused_by_reason == {"missing_column": 3}
    assert "'RW1_SPEED'" in rt.sink.decisions[0]["problems"][0]


@given(column=st.sampled_from(sorted(UNITS)))
@settings(max_examples=18, deadline=None)
def test_a_dimensioned_column_without_its_unit_is_refused(bundle, column):
    units = {k: v for k, v in UNITS.items() if k != column}
    rt = runtime_of(bundle)
    for rec in csv_records([csv_header(units), csv_row(1), csv_row(2)]):
        rt.cycle(rec)
    assert rt.stats.refused_by_reason == {"unit_missing": 2}
    problem = rt.sink.decisions[0]["problems"][0]
    assert f"{column!r} (expected [{UNITS[column]}])" in problem and "never assumed" in problem


def test_dimensionless_columns_need_no_bracket(bundle):
    rt = runtime_of(bundle)
    for rec in csv_records([csv_header(UNITS), csv_row(1)]):
        rt.cycle(rec)
    assert rt.stats.recommendations == 1


def spelled(unit, choice):
    from schemas.quantity import (
        DIMENSIONS,  # noqa: F401 - the ground side derives the table
        unit_spellings,
    )

    dims = {"s": "time", "deg": "angle", "deg/s": "angular_velocity", "km": "length",
            "km/s": "velocity", "rpm": "angular_velocity", "V": "voltage", "mA": "current"}
    table = sorted(unit_spellings(unit, dims[unit]))
    return table[choice % len(table)]


@given(choices=st.lists(st.integers(0, 1000), min_size=len(UNITS), max_size=len(UNITS)))
@settings(max_examples=25, deadline=None)
def test_unit_spellings_give_the_same_decisions(bundle, choices):
    other = {c: spelled(u, k) for (c, u), k in zip(UNITS.items(), choices, strict=True)}
    decide = []
    for units in (UNITS, other):
        rt = runtime_of(bundle)
        for rec in csv_records([csv_header(units), csv_row(1), csv_row(7)]):
            rt.cycle(rec)
        decide.append([(d["action"], d["probs"]) for d in rt.sink.decisions])
        assert rt.stats.recommendations == 2, rt.sink.decisions[0]["problems"]
    assert decide[0] == decide[1]


def test_unknown_spellings_and_other_units_are_still_refused(bundle):
    for said in ("MA", "ma", "A", "amps?"):
        rt = runtime_of(bundle)
        rt.cycle(good_record() | {"units": {"EPS_BATT_I": said}})
        assert rt.stats.refused_by_reason == {"unit_mismatch": 1}, said
    rt = runtime_of(bundle)
    rt.cycle(good_record() | {"units": {"RW1_SPEED": "RPM", "EPS_BATT_I": "milliampere"}})
    assert rt.stats.recommendations == 1


def test_a_shipped_factor_converts_the_value(lime):
    config = lime.translator_config
    cols = tuple(c.model_copy(update={"unit_spellings": {"krpm": 1000.0}})
                 if c.column == "RW1_SPEED" else c for c in config.columns)
    book = UnitBook(config.model_copy(update={"columns": cols}))
    rec = book.apply({"RW1_SPEED": "3", "units": HeaderUnits(UNITS | {"RW1_SPEED": "krpm"})})
    assert rec["RW1_SPEED"] == 3000.0 and rec["units"]["RW1_SPEED"] == "rpm"


def test_the_bundle_stage_checks_every_spelling_with_unyt(lime):
    from pipeline.training.export import check_translator
    from schemas.errors import StageError

    config = lime.translator_config
    assert dict(config.columns[13].unit_spellings) == {"RPM": 1.0, "Rpm": 1.0}
    check_translator(config, lime.observation_spec)
    for spelling, factor in (("RPM", 2.0), ("rad/s", 1.0), ("furlong", 1.0)):
        cols = tuple(c.model_copy(update={"unit_spellings": {spelling: factor}})
                     if c.column == "RW1_SPEED" else c for c in config.columns)
        with pytest.raises(StageError, match=f"unit spelling '{spelling}'"):
            check_translator(config.model_copy(update={"columns": cols}), lime.observation_spec)


# -- sockets ---------------------------------------------------------------------------------

def test_a_tcp_line_without_an_end_is_refused_once_and_the_next_served(built, tmp_path):
    port = free_port(socket.SOCK_STREAM)
    th, port, box = _serve_thread(built.directory, f"tcp:{port}", tmp_path / "out", max_cycles=3,
                                  sink=JsonLinesSink(tmp_path / "out"))
    with socket.create_connection(("127.0.0.1", port), timeout=5) as s:
        s.sendall(b"[" * (4 * MAX_RECORD_BYTES))
        s.sendall(b"\n" + json.dumps(good_record()).encode() + b"\n")
        s.sendall(b"[" * 5000 + b"\n")
        th.join(10)
    rt = box["rt"]
    assert rt.stats.refused_by_reason == {"too_large": 1, "too_deep": 1}
    assert rt.stats.recommendations == 1


@given(lines=st.lists(st.binary(max_size=40).map(lambda b: b.replace(b"\n", b"")) | st.integers(
           MAX_RECORD_BYTES - 2, MAX_RECORD_BYTES + 3).map(lambda n: b"{" * n), max_size=12),
       cuts=st.lists(st.integers(0, 4 * MAX_RECORD_BYTES), max_size=8), ends=st.booleans())
@settings(max_examples=150, deadline=None)
def test_tcp_framing_loses_nothing_and_buffers_at_most_the_limit(lines, cuts, ends):
    from flight_bundle.serve import LineFramer

    stream = b"\n".join(lines) + (b"\n" if ends else b"")
    framer, out = LineFramer(), []
    bounds = sorted({0, len(stream), *(c for c in cuts if c < len(stream))})
    for a, b in zip(bounds, bounds[1:], strict=False):
        out += framer.feed(stream[a:b])
        assert len(framer._buf) <= MAX_RECORD_BYTES
    out += framer.close()
    want = ["too_large" if len(ln) > MAX_RECORD_BYTES else ln for ln in lines if ln.strip()]
    got = [x.reason if isinstance(x, RefusedRecordError) else x for x in out]
    assert got == want


@pytest.fixture
def servers(monkeypatch):
    """Every :class:`Server` the test starts (to read its counts and stop it)."""
    from flight_bundle import serve as serve_mod

    made = []
    real = serve_mod.Server.__init__

    def init(self, *a, **kw):
        real(self, *a, **kw)
        made.append(self)

    monkeypatch.setattr(serve_mod.Server, "__init__", init)
    return made


@pytest.mark.slow
def test_udp_datagrams_dropped_by_the_kernel_are_counted(built, tmp_path, servers, monkeypatch):
    from flight_bundle import serve as serve_mod

    monkeypatch.setattr(serve_mod, "UDP_RECEIVE_BUFFER", 16_384)  # a small queue: drops happen
    sent = 3000
    th, port, box = _serve_thread(built.directory, f"udp:{free_port()}", tmp_path / "out",
                                  sink=JsonLinesSink(tmp_path / "out"))
    stats = servers[0].runtime.stats
    payload = json.dumps(good_record()).encode()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        for _ in range(sent):  # a burst faster than the loop serves
            s.sendto(payload, ("127.0.0.1", port))
        before = -1
        while stats.cycles != before:  # until the queue has drained
            before = stats.cycles
            time.sleep(0.3)
        # the kernel's count rides on the next datagram received
        s.sendto(payload, ("127.0.0.1", port))
        time.sleep(0.3)
    servers[0].stop()
    th.join(10)
    assert stats.cycles + stats.dropped == sent + 1 and stats.refused == 0
    assert stats.dropped > 0
    events = read_jsonl(tmp_path / "out" / "events.jsonl")
    reported = sum(e["detail"]["new"] for e in events if e["kind"] == "input_dropped")
    assert reported == stats.dropped
    print(f"udp burst of {sent}: {stats.cycles} served, {stats.dropped} dropped and counted")


# -- the real console script on a hostile file -----------------------------------------------

def hostile_csv(path):
    names = list(good_record()) + ["SPARE", "SPARE"]
    units = UNITS | {"RW2_SPEED": "RPM", "EPS_BATT_I": "milliampere"}
    lines = [csv_header(units, bom=True, names=names).encode()]
    good = 0
    for i in range(40):
        row = csv_row(i).strip() + ",0,0\n"
        kind = i % 8
        if kind == 1:
            row = row[:-1] + ',"open\n'
        elif kind == 3:
            row = "9" * (MAX_RECORD_BYTES + 5) + "\n"
        elif kind == 5:
            lines.append(row.encode()[:-5] + b"\xff\xfe\n")
            continue
        elif kind == 6:
            row = row.replace("600.0", "nan", 1) if "600.0" in row else "inf" + row[row.index(","):]
        else:
            good += 1
        lines.append(row.encode())
    path.write_bytes(b"".join(lines))
    return good, 40 - good


def hostile_jsonl(path):
    lines, good = [], 0
    for i in range(30):
        rec = good_record() | {"TIME_S": 60.0 * i}
        kind = i % 6
        if kind == 1:
            lines.append(b"[" * 5000 + b"]" * 5000)
        elif kind == 2:
            lines.append(json.dumps(rec).encode()[:-1] + b', "UNUSED": ' + b"8" * 1000 + b"}")
        elif kind == 3:
            lines.append(b'{"TIME_S": NaN, "x": "\xff"}')
        elif kind == 4:
            lines.append(json.dumps(rec | {"TIME_S": math.inf}).encode())
        else:
            good += 1
            lines.append(json.dumps(rec).encode())
    path.write_bytes(b"\xef\xbb\xbf" + b"\n".join(lines) + b"\n")
    return good, 30 - good


def test_the_real_serve_survives_a_hostile_file_into_the_downlink(built, tmp_path):
    path = tmp_path / "t.csv"
    good, bad = hostile_csv(path)
    proc = subprocess.run(
        [sys.executable, "-m", "flight_bundle.onboard_cli", "serve", str(built.archive),
         "--telemetry", str(path), "--outbox", str(tmp_path / "out")],
        capture_output=True, text=True, timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert (summary["recommendations"], summary["refused"]) == (good, bad)
    health = [json.loads(ln.split(" ", 1)[1]) for ln in proc.stderr.splitlines()
              if ln.startswith("health ")][-1]
    assert health["sink_errors"] == 0 and health["internal_errors"] == 0
    assert health["refused_by_reason"] == summary["refused_by_reason"]
    assert list((tmp_path / "out").iterdir())


@pytest.mark.parametrize("make", [hostile_csv, hostile_jsonl], ids=["csv", "jsonl"])
def test_the_real_serve_survives_a_hostile_file(built, tmp_path, make):
    path = tmp_path / ("t.csv" if make is hostile_csv else "t.jsonl")
    good, bad = make(path)
    proc = subprocess.run(
        [sys.executable, "-m", "flight_bundle.onboard_cli", "serve", str(built.directory),
         "--telemetry", str(path), "--outbox", str(tmp_path / "out"), "--outbox-format", "jsonl"],
        capture_output=True, text=True, timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout.strip().splitlines()[-1])
    assert summary["recommendations"] == good and summary["refused"] == bad
    assert sum(summary["refused_by_reason"].values()) == bad
    decided = [d for d in read_jsonl(tmp_path / "out" / "decisions.jsonl") if d["action"]]
    assert len(decided) == good
    assert [d["telemetry"]["TIME_S"] for d in decided] == [
        60.0 * i for i in range(40 if make is hostile_csv else 30)
        if (i % 8 in (0, 2, 4, 7) if make is hostile_csv else i % 6 in (0, 5))]
    decisions = read_jsonl(tmp_path / "out" / "decisions.jsonl")
    assert len(decisions) == good + bad
    assert all(d["time_s"] < 1e6 for d in decisions)  # mission time, never the wall clock
    events = read_jsonl(tmp_path / "out" / "events.jsonl")
    health = [e["detail"] for e in events if e["kind"] == "health"][-1]
    assert health["refused_by_reason"] == summary["refused_by_reason"]
    if make is hostile_csv:
        assert summary["refused_by_reason"] == {
            "csv_syntax": 5, "too_large": 5, "not_utf8": 5, "non_finite": 5}
        assert summary["columns_refused"] == 1
        header = [e["detail"] for e in events if e["kind"] == "csv_header"]
        assert list(header[0]["refused"]) == ["SPARE"]
    else:
        assert summary["refused_by_reason"] == {
            "too_deep": 5, "non_finite": 10, "not_utf8": 5}


def test_the_health_check_shows_refusals_by_reason(built, tmp_path):
    from flight_bundle.serve import check_heartbeat, serve

    path = tmp_path / "t.jsonl"
    hostile_jsonl(path)
    beat = tmp_path / "hb.json"
    serve(built.directory, str(path), tmp_path / "out", install_signals=False,
          sink=JsonLinesSink(tmp_path / "out"), heartbeat=beat)
    status = check_heartbeat(beat, 300)
    assert "30 cycles, 20 refused (non_finite 10, not_utf8 5, too_deep 5), 0 dropped" in status
