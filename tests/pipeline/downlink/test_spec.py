"""docs/downlink.md against the code: its generated tables, and its worked example read as it says.

The example reader below is written from the document alone (its offsets, byte orders, CRC,
predictors and prefix code), in plain Python, sharing nothing with the codec but the zstd
library; it must give what the project's decoder gives.
"""

from __future__ import annotations

import copy
import json
import math
import re
import struct
import zlib

import pytest
import zstandard

from flight_bundle.downlink.encoder import Encoder
from pipeline.downlink.decode import decode
from schemas.packet import SCHEMA_VERSION, FieldSpec, PacketConfig, PacketLayout, StreamLayout
from schemas.specs import FeatureComponent, ObservationSpec
from schemas.telemetry import TranslatorColumn, TranslatorConfig
from tests.pipeline.downlink import spec_tables

ZSTD_MAGIC = b"\x28\xb5\x2f\xfd"


def _section(name: str) -> str:
    text = spec_tables.DOC.read_text()
    m = re.search(rf"<!-- generated: {name} -->\n(.*?)<!-- end -->", text, re.S)
    assert m, f"docs/downlink.md has no section {name!r}"
    return m[1]


def _hex_of(section: str) -> bytes:
    dump = re.search(r"```text\n(.*?)```", section, re.S)[1]
    return bytes.fromhex("".join(line.split(None, 1)[1] for line in dump.splitlines()))


def test_the_generated_sections_are_what_the_code_defines():
    text = spec_tables.DOC.read_text()
    assert set(spec_tables.SECTIONS) == set(re.findall(r"<!-- generated: ([a-z0-9-]+) -->", text))
    assert spec_tables.render(text) == text, (
        "docs/downlink.md drifted from the code: run "
        "PYTHONPATH=$PWD .venv/bin/python -m tests.pipeline.downlink.spec_tables")


def test_the_encoder_writes_the_example_bytes_the_spec_shows():
    name, raw = spec_tables.example_tier_packet()
    assert raw == _hex_of(_section("example-hex"))
    assert name in _section("example-hex")
    body = _hex_of(_section("example-body"))
    assert raw[-2 - len(body) : -2] == body  # the frame's one raw block: the body as it is


# -- a reader written from the spec -----------------------------------------------------------


def _crc16_ccitt_false(data: bytes) -> int:
    crc = 0xFFFF
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021 if crc & 0x8000 else crc << 1) & 0xFFFF
    return crc


def _packet(raw: bytes) -> dict:
    """Sections 2.1-2.3: the headers at their documented offsets, the CRC checked."""
    assert _crc16_ccitt_false(raw[:-2]) == int.from_bytes(raw[-2:], "big")
    word, seq, length = struct.unpack(">HHH", raw[:6])
    assert length + 7 == len(raw)
    coarse, fine, version, layout_id, run_id = struct.unpack(">IHBII", raw[6:21])
    return {"version": word >> 13, "type": word >> 12 & 1, "secondary": word >> 11 & 1,
            "apid": word & 0x7FF, "seq_flags": seq >> 14, "seq": seq & 0x3FFF,
            "time": coarse + fine / 65536, "schema": version, "layout_id": layout_id,
            "run_id": run_id, "user_data": raw[21:-2]}


def _layout(read: list[dict]) -> dict:
    """Section 3: the meta packets among ``read`` -> the layout JSON, its id checked.

    The meta packets are the ones whose user data starts with the zstd magic number or that are
    segmented; a segmented run goes first (1), continuations (0), last (2) on consecutive counts.
    """
    meta = [p for p in read if p["user_data"][:4] == ZSTD_MAGIC or p["seq_flags"] != 3]
    first = next(p for p in meta if p["user_data"][:4] == ZSTD_MAGIC)
    run = [first]
    if first["seq_flags"] != 3:
        assert first["seq_flags"] == 1
        by_seq = {p["seq"]: p for p in meta if p["apid"] == first["apid"]}
        while run[-1]["seq_flags"] != 2:
            run.append(by_seq[(run[-1]["seq"] + 1) % 2**14])
            assert run[-1]["seq_flags"] in (0, 2)
    blob = zstandard.ZstdDecompressor().decompress(b"".join(p["user_data"] for p in run))
    (length,) = struct.unpack(">I", blob[:4])
    text = blob[4 : 4 + length]
    assert all(zlib.crc32(text) == p["layout_id"] for p in run)
    layout = json.loads(text)
    assert layout["meta_apid"] == first["apid"]
    return layout


def _canonical_code(lengths: list[int]) -> dict[str, int]:
    """Section 5.5: codeword (as a bit string) -> class."""
    out, code, prev = {}, 0, None
    for cls in sorted(range(len(lengths)), key=lambda c: (lengths[c], c)):
        if prev is not None:
            code = (code + 1) << (lengths[cls] - prev)
        prev = lengths[cls]
        out[format(code, f"0{lengths[cls]}b")] = cls
    return out


def _unzigzag(u: int) -> int:
    return (u >> 1) ^ -(u & 1)


def _body(body: bytes, fields: list[dict], first_cycle: int, header_time: float) -> tuple[list, dict, dict]:
    """Section 5: a body (without Sun parameters) -> columns of q, the special cells
    ``{(row, column): value}`` and the strings ``{row: [text, ...]}``."""
    n, cols, flags = struct.unpack_from("<HHB", body, 0)
    assert cols == len(fields) and not flags & ~3
    at = 5
    kind = list(body[at : at + cols])
    at += cols
    wcode = list(body[at : at + cols])
    at += cols
    coef = {}
    for c in range(cols):
        if kind[c] == 2:  # SINE
            (coef[c],) = struct.unpack_from("<i", body, at)
            at += 4
    width = {0: 0, 1: 1, 2: 2, 3: 4, 4: 8}
    h = min(2, n)
    u = [[0] * n for _ in range(cols)]
    for rows, nibble in ((range(h), 4), (range(h, n), 0)):
        codes = [(w >> nibble) & 15 for w in wcode]
        for w in (1, 2, 4, 8):  # byte plane, then column, then row
            sel = [c for c in range(cols) if width.get(codes[c]) == w]
            for b in range(w):
                for c in sel:
                    for r in rows:
                        u[c][r] |= body[at] << (8 * b)
                        at += 1
    bits = "".join(f"{x:08b}" for x in body[at:])
    pos = 0
    coded = False
    for c in range(cols):
        if wcode[c] & 15 != 5:
            continue
        table = _canonical_code(fields[c]["code"])
        for r in range(h, n):
            word = ""
            while word not in table:
                word += bits[pos]
                pos += 1
            cls = table[word]
            m = max(cls - 1, 0)
            u[c][r] = 0 if cls == 0 else (1 << m) | (int(bits[pos : pos + m], 2) if m else 0)
            pos += m
            coded = True
    pad = -pos % 8 if coded else 0
    assert set(bits[pos : pos + pad]) <= {"0"}  # padded with zero bits to a byte
    at += (pos + pad) // 8
    special = {}
    if flags & 1:  # section 5.6
        (count,) = struct.unpack_from("<H", body, at)
        at += 2
        rows = struct.unpack_from(f"<{count}H", body, at)
        cells = struct.unpack_from(f"<{count}H", body, at + 2 * count)
        codes = body[at + 4 * count : at + 5 * count]
        at += 5 * count
        for r, c, code in zip(rows, cells, codes, strict=True):
            if code == 4:  # RAW
                (special[r, c],) = struct.unpack_from("<d", body, at)
                at += 8
            else:
                special[r, c] = (None, math.nan, math.inf, -math.inf)[code]
    strings = {}
    if flags & 2:  # section 5.7
        (length,) = struct.unpack_from("<I", body, at)
        strings = dict(json.loads(body[at + 4 : at + 4 + length].decode()))
        at += 4 + length
    assert at == len(body)
    q = []
    for c, f in enumerate(fields):
        F = [_unzigzag(x) for x in u[c]]
        if f["key"] == "cycle":  # the head base (section 5.3)
            F[0] += first_cycle
        elif f["kind"] == "float" and (f["key"] == "time_s" or f.get("signal") == "time"):
            F[0] += round(header_time / (f["step"] * f.get("si_factor", 1.0)))
        if kind[c] == 0:  # OFFSET
            v = [F[0]] + [F[i] + F[0] for i in range(1, n)]
        elif kind[c] == 1:  # DELTA
            v = [sum(F[: i + 1]) for i in range(n)]
        else:  # SINE
            assert kind[c] == 2
            v = [F[0], F[0] + F[1]][:n]
            for i in range(2, n):
                v.append(F[i] + round((coef[c] / 2**29) * float(v[i - 1])) - v[i - 2])
        q.append(v)
    return q, special, strings


def _values(q: list, special: dict, fields: list[dict]) -> list[list]:
    """Section 3's kinds: integers -> values, the special cells over them."""
    out = []
    for c, f in enumerate(fields):
        if f["kind"] == "enum":
            got = [f["choices"][x] if 0 <= x < len(f["choices"]) else None for x in q[c]]
        elif f["kind"] == "int":
            got = list(q[c])
        else:
            got = [x * f["step"] for x in q[c]]
        for (r, cc), v in special.items():
            if cc == c:
                got[r] = v
        out.append(got)
    return out


def _column_name(f: dict) -> str:
    return "time [s]" if f["name"] == "time_s" else (
        f["name"] if f["kind"] != "float" else f"{f['name']} [{f['unit']}]")


def _same(a: list, b: list) -> bool:
    return len(a) == len(b) and all(
        x == y or (isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y))
        for x, y in zip(a, b, strict=True))


def test_the_worked_example_decodes_by_following_the_spec():
    packets = spec_tables.example_packets()
    read = {name: _packet(raw) for name, raw in packets.items()}
    (meta,) = [p for p in read.values() if p["apid"] == 0x11F]
    (tier,) = [p for p in read.values() if p["apid"] == 0x100]
    assert _hex_of(_section("example-hex")) == packets[next(n for n in packets if "_100_" in n)]
    for p in (meta, tier):
        assert (p["version"], p["type"], p["secondary"], p["schema"]) == (0, 0, 1, SCHEMA_VERSION)
    layout = _layout([meta])
    shown = re.search(r"```json\n(.*?)\n```", _section("example-layout"), re.S)[1]
    assert json.loads(shown) == layout
    assert tier["layout_id"] == meta["layout_id"] and tier["seq_flags"] == 3 and tier["seq"] == 0
    assert tier["run_id"] == meta["run_id"] == spec_tables.EXAMPLE_RUN_ID
    (stream,) = layout["streams"]
    fields = stream["fields"]
    flags, k, first_cycle, records = struct.unpack(">BHIH", tier["user_data"][:9])
    assert (flags, k, first_cycle, records) == (0, 1, 0, 6)
    assert tier["user_data"][9:13] == ZSTD_MAGIC
    body = zstandard.ZstdDecompressor().decompress(tier["user_data"][9:])
    q, special, strings = _body(body, fields, first_cycle, tier["time"])
    assert not special and not strings

    decoded = decode(packets_in=list(packets.items())).decisions
    records_in = spec_tables.example_records()
    for f, got in zip(fields, _values(q, special, fields), strict=True):
        assert decoded[_column_name(f)].to_list() == got, f["name"]
        where, _, sub = f["key"].partition("/")
        for r, record in zip(range(len(got)), records_in, strict=True):
            sent = record[where][sub] if sub else record[f["key"]]
            if f["kind"] == "float":
                assert got[r] == pytest.approx(sent, abs=f["step"] / 2 * (1 + 1e-9))
            elif f["kind"] == "enum":
                assert got[r] == layout["actions"][sent]
            else:
                assert got[r] == sent


def test_specials_and_strings_read_by_the_spec_as_the_decoder_reads_them(tmp_path):
    records = spec_tables.example_records() * 2
    records = [{**copy.deepcopy(r), "cycle": i, "time_s": 1000.0 + 10.0 * i} for i, r in enumerate(records)]
    odd = {3: None, 4: math.nan, 5: math.inf, 6: -math.inf, 7: 1e300}
    for i, v in odd.items():
        records[i] = {**records[i], "telemetry": {"BATT_V": v}}
    del records[8]["probs"]["charge"]
    records[2] = {**records[2], "problems": ["BATT_V: below its valid range"]}
    enc = Encoder(PacketConfig(), tmp_path, spec_tables.example_layout(), fsync=False)
    for r in records:
        enc.add_decision(r)
    enc.close()
    packets = {p.name: p.read_bytes() for p in sorted(tmp_path.glob("*.pkt"))}
    read = [_packet(raw) for raw in packets.values()]
    layout = _layout(read)
    fields = layout["streams"][0]["fields"]
    (tier,) = [p for p in read if p["apid"] == 0x100]
    _, _, first_cycle, _ = struct.unpack(">BHIH", tier["user_data"][:9])
    body = zstandard.ZstdDecompressor().decompress(tier["user_data"][9:])
    q, special, strings = _body(body, fields, first_cycle, tier["time"])
    assert strings == {2: records[2]["problems"]}
    assert len(special) == len(odd) + 1

    got = decode(packets_in=list(packets.items())).decisions
    for f, values in zip(fields, _values(q, special, fields), strict=True):
        assert _same(got[_column_name(f)].to_list(), values), f["name"]
    assert got["problems"].to_list()[2] == records[2]["problems"]


def test_the_observation_residual_reads_by_the_spec(tmp_path):
    """Section 5.8 with one feature: the battery's charge fraction from its charge."""
    capacity_J, scale = 72000.0, 0.5
    translator = TranslatorConfig(
        columns=(TranslatorColumn(column="BATT_Q", signal="battery_charge", unit="kJ", si_factor=1000.0),),
        n_wheels=1, wheel_max_speed_rad_s=(600.0,), battery_capacity_J=capacity_J, battery_soc=(0.0, 1.0),
        battery_ocv_V=(6.0, 8.4), battery_internal_resistance_ohm=0.1)
    observation = ObservationSpec(components=(FeatureComponent(
        name="battery_charge_fraction", feature="battery_charge_fraction", unit="", scale=scale),))
    fields = (
        FieldSpec(name="cycle", key="cycle", unit="1", step=1, kind="int"),
        FieldSpec(name="time_s", key="time_s", unit="s", step=1e-3),
        FieldSpec(name="obs.battery_charge_fraction", key="observation/battery_charge_fraction", unit="1",
                  step=1e-4, residual="observation"),
        FieldSpec(name="tlm.BATT_Q", key="telemetry/BATT_Q", unit="kJ", step=1e-3, signal="battery_charge",
                  si_factor=1000.0),
        FieldSpec(name="obs.basis", key="basis", unit="1", step=1, kind="int"),
    )
    layout = PacketLayout(mission="example", actions=(), streams=(StreamLayout(tier=0, apid=0x100, fields=fields),),
                          events_apid=0x110, meta_apid=0x11F, translator=translator, observation=observation)
    charge_kJ = [50.0 + 0.37 * i for i in range(8)]
    seen = [q * 1000.0 / capacity_J / scale + (0.003 if i == 5 else 0.0) for i, q in enumerate(charge_kJ)]
    enc = Encoder(PacketConfig(), tmp_path, layout, fsync=False)
    for i, (q, o) in enumerate(zip(charge_kJ, seen, strict=True)):
        enc.add_decision({"time_s": 2000.0 + i, "cycle": i, "telemetry": {"BATT_Q": q},
                          "observation": {"battery_charge_fraction": o}, "probs": {}, "problems": []})
    enc.close()
    packets = {p.name: p.read_bytes() for p in sorted(tmp_path.glob("*.pkt"))}
    read = [_packet(raw) for raw in packets.values()]
    spec = _layout(read)
    (tier,) = [p for p in read if p["apid"] == 0x100]
    _, _, first_cycle, _ = struct.unpack(">BHIH", tier["user_data"][:9])
    body = zstandard.ZstdDecompressor().decompress(tier["user_data"][9:])
    cols = spec["streams"][0]["fields"]
    q, special, _ = _body(body, cols, first_cycle, tier["time"])
    assert not special
    obs, tlm, basis = (next(c for c, f in enumerate(cols) if f["name"] == n)
                       for n in ("obs.battery_charge_fraction", "tlm.BATT_Q", "obs.basis"))
    assert q[basis] == [1] * len(charge_kJ)
    t, o = cols[tlm], cols[obs]
    component = spec["observation"]["components"][0]
    for r in range(len(charge_kJ)):  # derived = the charge in SI / capacity / the component's scale
        derived = (q[tlm][r] * t["step"]) * t["si_factor"] / spec["translator"]["battery_capacity_J"]
        q[obs][r] += round(derived / component["scale"] / o["step"])
    got = decode(packets_in=list(packets.items())).decisions
    values = _values(q, special, cols)
    assert got["obs.battery_charge_fraction [1]"].to_list() == values[obs]
    assert values[obs] == pytest.approx(seen, abs=o["step"] / 2 * (1 + 1e-9))


def test_thinning_and_splitting_read_by_the_spec(tmp_path):
    """Sections 2.4, 4 and 6: a window over budget keeps every k-th record, split over packets
    on consecutive counts, each with the window's tier header."""
    config = PacketConfig(max_packet_bytes=256, byte_budget_per_pass=900)
    enc = Encoder(config, tmp_path, spec_tables.example_layout(), fsync=False)
    records = 400
    for i in range(records):
        p = 0.5 + 0.4 * math.sin(i / 7.0)
        enc.add_decision({"time_s": 1000.0 + 10.0 * i, "cycle": i, "action_index": 0 if p > 0.5 else 1,
                          "probs": {"drift": p, "charge": 1.0 - p},
                          "telemetry": {"BATT_V": 7.4 + 0.01 * math.cos(i / 5.0)}, "problems": []})
    enc.close()
    packets = {p.name: p.read_bytes() for p in sorted(tmp_path.glob("*.pkt"))}
    read = [_packet(raw) for raw in packets.values()]
    layout = _layout(read)
    fields = layout["streams"][0]["fields"]
    tier = [p for p in read if p["apid"] == 0x100]
    assert len(tier) > 1 and all(len(raw) <= config.max_packet_bytes for raw in packets.values())
    assert [p["seq"] for p in tier] == list(range(len(tier)))  # file order = count order here
    heads = {struct.unpack(">BHIH", p["user_data"][:9]) for p in tier}
    (flags, k, first_cycle, window),  = heads  # one window: the same header in every packet
    assert (flags, first_cycle, window) == (0, 0, records) and k > 1
    cycles = []
    for p in tier:
        body = zstandard.ZstdDecompressor().decompress(p["user_data"][9:])
        q, _, _ = _body(body, fields, first_cycle, p["time"])
        cycles += q[0]
        assert p["time"] == 1000.0 + 10.0 * q[0][0]  # a packet's time is its first row's
    assert cycles == list(range(0, records, k))
    got = decode(packets_in=list(packets.items()))
    assert got.decisions["cycle"].to_list() == cycles
    assert [(t.k, t.window_records, t.kept) for t in got.thinning] == [(k, records, len(cycles))]
