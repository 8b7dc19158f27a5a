"""Hostile beacon input: ``pipeline beacons decode`` never crashes and never drops silently.

Generated hex files (real CPSat frames, the same with flipped bits or cut short, random hex,
text, blank lines and comments), SatNOGS DB JSON exports (any JSON, elements of any shape,
timestamps at the calendar's edges, nesting past the parser's depth) and CSV exports
(quotes, delimiters, fields past the csv module's limit): every input line or element ends in
exactly one outcome (a record, refused, skipped or a duplicate), or the whole file is refused
with a :class:`~schemas.errors.TelemetryError` naming it.
"""

from __future__ import annotations

import json
from collections import Counter

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pipeline.beacons.ingest import ingest
from schemas.errors import TelemetryError
from tests.pipeline.beacons.conftest import cpsat_frames

FUZZ = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def _outcomes(result) -> Counter:
    """Input position -> how many outcomes it had."""
    seen = Counter(r.frame for r in result.records)
    seen.update(r.index for r in result.refused)
    seen.update(r.index for r in result.skipped)
    seen.update(frame for frame, _ in result.duplicates)
    return seen


@st.composite
def frames(draw):
    """A real frame, a damaged one, or random bytes."""
    real = list(cpsat_frames().values())
    frame = bytearray(draw(st.sampled_from(real)))
    how = draw(st.sampled_from(["as is", "flip", "cut", "random"]))
    if how == "flip":
        for _ in range(draw(st.integers(1, 8))):
            i = draw(st.integers(0, len(frame) - 1))
            frame[i] ^= 1 << draw(st.integers(0, 7))
    elif how == "cut":
        del frame[draw(st.integers(1, len(frame) - 1)):]
    elif how == "random":
        frame = bytearray(draw(st.binary(min_size=1, max_size=300)))
    return bytes(frame)


hex_lines = st.one_of(
    frames().map(bytes.hex),
    frames().map(lambda f: " ".join(f"{b:02X}" for b in f)),  # spaced, upper case
    st.text(max_size=40).map(lambda t: t.replace("\n", " ").replace("\r", " ")),
    st.just(""), st.just("# a comment"), st.just("0x"), st.just("abc"),  # odd length
    st.integers(8193, 20000).map(lambda n: "ab" * n),  # longer than a frame may be
)


@FUZZ
@given(lines=st.lists(hex_lines, max_size=20))
def test_any_hex_file_gives_each_line_one_outcome(satnogs, cpsat_mission, tmp_path_factory, lines):
    path = tmp_path_factory.mktemp("hex") / "frames.hex"
    path.write_text("\n".join(lines) + "\n")
    result = ingest(cpsat_mission, path)
    content = [n for n, line in enumerate(path.read_text().splitlines(), start=1)
               if line.split("#", 1)[0].strip()]
    seen = _outcomes(result)
    assert sorted(seen) == content and set(seen.values()) <= {1}, (seen, content)
    line_refusals = sum(r.reason.startswith("line ") for r in result.refused)  # not even a frame
    assert result.frames + line_refusals == len(content)


json_any = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=12),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner, max_size=3),
    max_leaves=8)
timestamps = st.one_of(
    st.datetimes().map(lambda d: d.isoformat() + "Z"),
    st.sampled_from(["9999-12-31T23:59:59-05:00", "0001-01-01T00:00:00+05:00", "2026-13-01T00:00:00Z",
                     "yesterday", "", "2026-10-07 11:25:15"]),
    json_any,
)
elements = st.one_of(
    st.fixed_dictionaries({"frame": frames().map(bytes.hex)}, optional={
        "timestamp": timestamps, "norad_cat_id": st.integers() | st.text(max_size=4) | st.booleans(),
        "station_id": json_any, "observer": json_any}),
    st.fixed_dictionaries({"frame": json_any}),
    json_any,
)


@FUZZ
@given(items=st.lists(elements, max_size=12), paged=st.booleans())
def test_any_json_export_gives_each_element_one_outcome(satnogs, cpsat_mission, tmp_path_factory,
                                                         items, paged):
    path = tmp_path_factory.mktemp("json") / "export.json"
    path.write_text(json.dumps({"results": items} if paged else items))
    result = ingest(cpsat_mission, path)
    seen = _outcomes(result)
    assert sorted(seen) == list(range(1, len(items) + 1)) and set(seen.values()) <= {1}


@pytest.mark.parametrize("text", ["[" * 100_000 + "]" * 100_000, '{"results": 3}', "[1, 2", "7"])
def test_a_json_file_that_is_no_export_is_refused_whole_naming_it(satnogs, cpsat_mission, tmp_path, text):
    path = tmp_path / "export.json"
    path.write_text(text)
    with pytest.raises(TelemetryError, match="export.json"):
        ingest(cpsat_mission, path)


csv_cells = st.one_of(timestamps.map(str), frames().map(bytes.hex), st.text(max_size=20),
                      st.just('"'), st.just('a"b'), st.integers(140_000, 150_000).map(lambda n: "x" * n))


@FUZZ
@given(rows=st.lists(st.lists(csv_cells, max_size=4), max_size=12), delimiter=st.sampled_from(["|", ","]))
def test_any_csv_export_gives_each_row_one_outcome(satnogs, cpsat_mission, tmp_path_factory, rows,
                                                   delimiter):
    path = tmp_path_factory.mktemp("csv") / "export.csv"
    lines = [delimiter.join(cells).replace("\n", " ").replace("\r", " ") for cells in rows]
    path.write_text("\n".join(lines) + "\n")
    result = ingest(cpsat_mission, path)
    all_lines = path.read_text().splitlines()
    content = [n for n, line in enumerate(all_lines, start=1) if line.strip()]
    header = next((line for line in all_lines if line.strip()), "")
    cells = [c.strip().lower() for c in header.split("|" if "|" in header or "," not in header else ",")]
    if "frame" in cells and "timestamp" in cells:
        content = content[1:]  # a header row is no record
    seen = _outcomes(result)
    assert sorted(seen) == content and set(seen.values()) <= {1}, (seen, content)


def test_a_timestamp_at_the_calendars_edge_is_refused_with_its_element(satnogs, cpsat_mission, tmp_path):
    good = next(iter(cpsat_frames().values())).hex()
    path = tmp_path / "export.json"
    path.write_text(json.dumps([{"frame": good, "timestamp": "9999-12-31T23:59:59-05:00"},
                                {"frame": good, "timestamp": "2026-10-07T11:25:15Z"}]))
    result = ingest(cpsat_mission, path)
    assert [r.index for r in result.refused] == [1] and "outside the years" in result.refused[0].reason
    assert [r.frame for r in result.records] == [2]


def test_a_decoder_value_beyond_any_float_is_a_note_not_a_crash():
    from pipeline.beacons.ingest import _number, _shown

    assert _number(10**400) is None and _number(7) == 7.0 and _number(float("inf")) is None
    assert _shown(10**5000) == "an integer of 16610 bits"  # repr would raise past 4300 digits
