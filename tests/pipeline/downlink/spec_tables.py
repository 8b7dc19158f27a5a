"""The generated sections of ``docs/downlink.md``, rendered from the codec's own definitions.

The wire spec's tables of code definitions (header fields, APIDs, predictor ids, width and
special codes, CRC parameters, the meta stream's keys, the worked example's bytes) are rendered
here from the constants the encoder and decoder use, so the document cannot drift from the code:
``tests/pipeline/downlink/test_spec.py`` fails when a section differs from what this renders.

Each section sits between ``<!-- generated: NAME -->`` and ``<!-- end -->`` in the document.
Rewrite them after a change of the wire::

    PYTHONPATH=$PWD .venv/bin/python -m tests.pipeline.downlink.spec_tables
"""

from __future__ import annotations

import re
import sys
import tempfile
import typing
from collections.abc import Callable
from pathlib import Path

import numpy as np

from flight_bundle.downlink import codec, predict, prefix, wire
from flight_bundle.downlink.encoder import Encoder
from flight_bundle.downlink.slots import SLOT_FILES
from schemas.packet import (
    CODE_CLASSES,
    CODE_MAX_LEN,
    CODES_FILE,
    DEFAULT_TELEMETRY_STEP_SI,
    EVENTS_OFFSET,
    META_OFFSET,
    SCHEMA_VERSION,
    FieldSpec,
    PacketConfig,
    PacketLayout,
    StreamLayout,
)
from schemas.specs import FeatureComponent, ObservationSpec
from schemas.telemetry import TranslatorColumn, TranslatorConfig

DOC = Path(__file__).resolve().parents[3] / "docs" / "downlink.md"
SECTION = re.compile(r"(<!-- generated: ([a-z0-9-]+) -->\n)(.*?)(<!-- end -->)", re.S)

# -- header tables ----------------------------------------------------------------------------

_STRUCT_TYPES = {"B": "u8", "H": "u16", "I": "u32", "Q": "u64", "b": "i8", "h": "i16", "i": "i32",
                 "d": "f64"}


def record_rows(record: np.dtype, meanings: dict[str, str], names: list[str] | None = None,
                start: int = 0) -> list[list[str]]:
    """``offset, size, type, field, meaning`` of the fields ``names`` (all: None) of a numpy
    record the codec reads its headers with; ``meanings`` must name exactly those fields."""
    names = list(record.names) if names is None else names
    if set(meanings) != set(names):
        raise ValueError(f"the record's fields are {names}, the spec describes {sorted(meanings)}")
    rows = []
    for name in names:
        dt, offset = record.fields[name][:2]
        kind = {"u": "u", "i": "i", "f": "f"}[dt.kind] + str(8 * dt.itemsize)
        if dt.itemsize > 1:
            kind += " BE" if dt.byteorder == ">" else " LE"
        rows.append([str(start + offset), str(dt.itemsize), kind, f"`{name}`", meanings[name]])
    return rows


def table(head: list[str], rows: list[list[str]]) -> str:
    out = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(out) + "\n"


#: The CCSDS 133.0-B-2 primary header as this downlink fills it: (field, bit offset, bits, value).
PRIMARY_FIELDS = (
    ("packet version number", 0, 3, "0"),
    ("packet type", 3, 1, "0 (telemetry)"),
    ("secondary header flag", 4, 1, "1 (always present)"),
    ("APID", 5, 11, "the stream's APID (see APIDs)"),
    ("sequence flags", 16, 2, "3 unsegmented; meta: 1 first, 0 continuation, 2 last"),
    ("packet sequence count", 18, 14, f"per APID, modulo {wire.SEQ_MODULO}"),
    ("packet data length", 32, 16, "bytes after the primary header, minus 1"),
)


def primary_header() -> str:
    # read the values back from a packet the wire module frames, so the table states what it writes
    raw = wire.frame(0x123, wire.SEQ_MODULO + 5, 1.5, 0, b"\x00\x01")
    bits = int.from_bytes(raw[: wire.PRIMARY_LEN], "big")
    got = {}
    for name, at, width, _ in PRIMARY_FIELDS:
        got[name] = bits >> (8 * wire.PRIMARY_LEN - at - width) & ((1 << width) - 1)
    expect = {"packet version number": 0, "packet type": 0, "secondary header flag": 1, "APID": 0x123,
              "sequence flags": 3, "packet sequence count": 5,
              "packet data length": len(raw) - wire.PRIMARY_LEN - 1}
    if got != expect:
        raise ValueError(f"the primary header is not what the spec says: {got} != {expect}")
    word = {name: (at, width) for name, at, width, _ in PRIMARY_FIELDS}
    masks = {"APID": wire.APID_MASK, "secondary header flag": wire.SECONDARY_HEADER_FLAG}
    for name, mask in masks.items():  # the first 16-bit word
        at, width = word[name]
        if mask != ((1 << width) - 1) << (16 - at - width):
            raise ValueError(f"{name}: mask 0x{mask:x} is not bits {at}..{at + width - 1}")
    at, width = word["packet sequence count"]
    flags_at, flags_width = word["sequence flags"]
    if (1 << width) - 1 != wire.SEQ_COUNT_MASK or 32 - flags_at - flags_width != wire.SEQ_FLAGS_SHIFT:
        raise ValueError("the sequence word's masks are not the spec's")
    if wire.LENGTH_BEYOND_FIELD != wire.PRIMARY_LEN + 1:
        raise ValueError("the packet data length is not CCSDS's")
    rows = [[str(at), str(width), name, value] for name, at, width, value in PRIMARY_FIELDS]
    return table(["bit", "bits", "field", "value in this downlink"], rows) + (
        f"\n{wire.PRIMARY_LEN} bytes, big-endian, bit 0 the most significant bit of byte 0.\n")


_SECONDARY_NAMES = ["coarse", "fine", "version", "layout_id", "run_id"]


def secondary_header() -> str:
    start = wire.HEADER_FIELDS.fields["coarse"][1]
    rows = record_rows(wire.HEADER_FIELDS, {
        "coarse": "CUC coarse time [s]: whole seconds of the packet's time",
        "fine": f"CUC fine time [1/{wire.FINE_PER_S:.0f} s]: `floor((t - coarse) * {wire.FINE_PER_S:.0f})`",
        "version": f"wire schema version, {SCHEMA_VERSION}",
        "layout_id": "CRC-32 of the layout JSON (see the meta stream)",
        "run_id": "the outbox's run: drawn at random when it starts, kept across restarts",
    }, _SECONDARY_NAMES, start=0)
    if start != wire.PRIMARY_LEN or wire.HEADER_FIELDS.itemsize != wire.PRIMARY_LEN + wire.SECONDARY_LEN:
        raise ValueError("the secondary header does not follow the primary header")
    return table(["offset", "bytes", "type", "field", "meaning"], rows) + (
        f"\n{wire.SECONDARY_LEN} bytes; offsets count from the packet's first byte.\n")


def tier_header() -> str:
    rows = record_rows(wire.TIER_HEADER_FIELDS, {
        "flags": "0 (no flag is defined; a decoder ignores them)",
        "thin_k": "every k-th record of the window is sent (1: none thinned)",
        "window_first_cycle": "`cycle` of the window's first record (modulo 2^32)",
        "window_records": "records in the window before thinning",
    })
    if wire.TIER_HEADER_FIELDS.itemsize != wire.TIER_HEADER.size:
        raise ValueError("wire.TIER_HEADER and wire.TIER_HEADER_FIELDS differ")
    return table(["offset", "bytes", "type", "field", "meaning"], rows) + (
        f"\n{wire.TIER_HEADER.size} bytes; offsets count from the first byte of the user data.\n")


def body_head() -> str:
    rows = record_rows(codec.BODY_HEAD_FIELDS, {
        "rows": "`n`: rows (records) in this packet, at least 1",
        "columns": "`n_cols`: columns, as many as the stream's fields",
        "flags": f"`0x{codec.FLAG_SPECIALS:02x}`: specials follow; `0x{codec.FLAG_STRINGS:02x}`: strings "
                 "follow; other bits 0",
    })
    if codec.BODY_HEAD_FIELDS.itemsize != codec.BODY_HEAD.size:
        raise ValueError("codec.BODY_HEAD and codec.BODY_HEAD_FIELDS differ")
    return table(["offset", "bytes", "type", "field", "meaning"], rows) + (
        f"\n{codec.BODY_HEAD.size} bytes; offsets count from the first byte of the decompressed body.\n")


# -- code tables ------------------------------------------------------------------------------


def apids() -> str:
    c = PacketConfig()
    tiers = sorted(c.tiers.items(), key=lambda kv: kv[1])
    rows = [[f"`apid_base + {t}`", f"0x{c.apid_base + t:03x}", f"decision tier {t}",
             f"by default the `{g}` fields"] for g, t in tiers]
    rows += [[f"`apid_base + 0x{EVENTS_OFFSET:02x}`", f"0x{c.apid_base + EVENTS_OFFSET:03x}", "events",
              "JSON lines: updates, errors, state notes"],
             [f"`apid_base + 0x{META_OFFSET:02x}`", f"0x{c.apid_base + META_OFFSET:03x}", "meta",
              "the layout JSON (with the prefix codes)"]]
    return table(["APID", "default", "stream", "content"], rows) + (
        f"\n`apid_base` defaults to 0x{c.apid_base:03x}; tiers are 0..{EVENTS_OFFSET - 1}.\n")


#: What each predictor id means (the prose of the spec explains each).
PREDICTOR_NAMES = {
    "OFFSET": "`q[i] - q[0]`",
    "DELTA": "`q[i] - q[i-1]`",
    "SINE": "`q[i] - (rint(c q[i-1]) - q[i-2])`, `c = coef / 2^29`",
}


def predictors() -> str:
    ids = {name: getattr(predict, name) for name in PREDICTOR_NAMES if hasattr(predict, name)}
    if sorted(ids.values()) != list(range(predict.N_PREDICTORS)):
        raise ValueError(f"predictor ids {ids} are not 0..{predict.N_PREDICTORS - 1}: name them here")
    rows = [[str(i), f"`{name}`", PREDICTOR_NAMES[name]] for name, i in sorted(ids.items(), key=lambda kv: kv[1])]
    return table(["id", "name", "residual of rows 2 .. n-1"], rows) + (
        f"\nA predictor byte of {predict.N_PREDICTORS} or more marks the body damaged.\n")


def widths() -> str:
    rows = [[str(code), f"{w} B" if w else "0 (every value is 0, no bytes)", "heads and rest"]
            for code, w in enumerate(codec.WIDTHS)]
    rows.append([str(prefix.CODED), "prefix coded", "rest only, columns with a code"])
    return table(["code", "width", "for"], rows) + (
        "\nLow nibble: the rest rows' code; high nibble: the head rows' code. Any other code marks "
        "the body damaged.\n")


def specials() -> str:
    names = [("MISSING", "missing (decodes to null)"), ("NAN", "NaN"), ("POS_INF", "+inf"),
             ("NEG_INF", "-inf"), ("RAW", "the value as an f64 (finite, too large to quantise)")]
    rows = [[str(getattr(codec, n)), f"`{n}`", meaning] for n, meaning in names]
    return table(["code", "name", "cell"], rows)


def _dtype_name(dt: np.dtype) -> str:
    name = {"u": "u", "i": "i", "f": "f"}[dt.kind] + str(8 * dt.itemsize)
    return name + ((" BE" if dt.byteorder == ">" else " LE") if dt.itemsize > 1 else "")


def body_tail() -> str:
    """The specials' and strings' parts, from the records the codec writes them with."""
    count = np.dtype(codec.SPECIALS_COUNT.format)
    length = np.dtype(codec.STRINGS_LENGTH.format)
    rows = [["specials", "count", _dtype_name(count), "1"],
            ["specials", "row of each cell", _dtype_name(codec.SPECIAL_ROW), "count"],
            ["specials", "column of each cell", _dtype_name(codec.SPECIAL_COLUMN), "count"],
            ["specials", "code of each cell", _dtype_name(codec.SPECIAL_CODE), "count"],
            ["specials", f"value of each `RAW` ({codec.RAW}) cell, in cell order", _dtype_name(codec.SPECIAL_VALUE),
             "cells with code `RAW`"],
            ["strings", "length of the JSON", _dtype_name(length), "1"],
            ["strings", "UTF-8 JSON `[[row, [text, ...]], ...]`", "bytes", "length"]]
    return table(["part", "field", "type", "how many"], rows)


def _crc_reference(data: bytes, poly: int, init: int) -> int:
    crc = init
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = (crc << 1 ^ poly if crc & 0x8000 else crc << 1) & 0xFFFF
    return crc


def crc() -> str:
    poly, init = 0x1021, 0xFFFF
    check = wire.crc16(b"123456789")
    probe = bytes(range(256)) * 3
    if check != _crc_reference(b"123456789", poly, init) or wire.crc16(probe) != _crc_reference(probe, poly, init):
        raise ValueError("wire.crc16 is not CRC-16/CCITT-FALSE")
    rows = [["name", "CRC-16/CCITT-FALSE (the ECSS-E-70-41 packet error control)"],
            ["width", "16"], ["polynomial", f"0x{poly:04x}"], ["init", f"0x{init:04X}"],
            ["reflect in / out", "no / no"], ["xor out", "0x0000"],
            ["check (`123456789`)", f"0x{check:04X}"],
            ["covers", "every byte of the packet before it, primary header included"],
            ["stored", f"the last {wire.CRC_LEN} bytes, big-endian"]]
    return table(["parameter", "value"], rows)


def constants() -> str:
    rows = [
        ["`SCHEMA_VERSION`", str(SCHEMA_VERSION), "the only version this decoder reads"],
        ["`SEQ_MODULO`", str(wire.SEQ_MODULO), "sequence counts wrap here"],
        ["`HEADS`", str(codec.HEADS), "head rows of every column"],
        ["`SINE_ONE`", f"2^{predict.SINE_ONE.bit_length() - 1}", "fixed-point scale of a sinusoid coefficient"],
        ["`LIMIT`", f"2^{int(predict.LIMIT).bit_length() - 1}",
         "quantised values at or beyond it are special (`RAW`); float predictions are clipped to it"],
        ["`CODE_CLASSES`", str(CODE_CLASSES), "classes of a prefix-coded residual (bit lengths 0..64)"],
        ["`CODE_MAX_LEN`", f"{CODE_MAX_LEN} bit", "longest codeword"],
        ["`MISS_BITS`", f"0x{codec.MISS_BITS:016X}", "encoder-internal NaN marking a missing cell (never sent)"],
    ]
    return table(["name", "value", "meaning"], rows)


def _type_name(annotation: typing.Any) -> str:
    if isinstance(annotation, type) and not typing.get_args(annotation):
        return annotation.__name__
    text = str(annotation)
    for prefix_ in ("typing.", "schemas.specs.", "schemas.telemetry.", "schemas.packet."):
        text = text.replace(prefix_, "")
    return text.replace("NoneType", "None").replace("|", "or")


def _attribute_docs(model: type) -> dict[str, str]:
    """The ``Attributes:`` section of a Google-style docstring, one line per attribute."""
    doc = (model.__doc__ or "").partition("Attributes:")[2]
    out: dict[str, str] = {}
    name = None
    for line in doc.splitlines():
        m = re.match(r"^ {8}(\w+): (.*)", line)
        if m:
            name = m[1]
            out[name] = m[2].strip()
        elif name and line.startswith(" " * 12):
            out[name] += " " + line.strip()
        elif line.strip():
            name = None
    return {k: _markdown(v) for k, v in out.items()}


#: Meanings of the keys whose model's docstring has no ``Attributes:`` section.
_MEANINGS = {
    "StreamLayout": {"tier": "the tier (0 = most important, thinned last)",
                     "apid": "the APID its packets go out on",
                     "fields": "its columns, in body order; the first is `cycle`"},
    "ObservationSpec": {"components": "the observation's components, in policy-input order"},
}


def _markdown(text: str) -> str:
    """A docstring's reST as Markdown inside a table cell."""
    text = re.sub(r":\w+:`~?([^`]+)`", r"`\1`", text).replace("``", "`")
    return text.replace("|", "/")


def _model_rows(model: type) -> list[list[str]]:
    docs = _attribute_docs(model) or _MEANINGS.get(model.__name__, {})
    rows = []
    for name, info in model.model_fields.items():
        default = "required" if info.is_required() else f"`{info.get_default(call_default_factory=True)!r}`"
        rows.append([f"`{name}`", f"`{_type_name(info.annotation)}`", default, docs.get(name, "")])
    return rows


def layout_keys() -> str:
    out = []
    for model in (PacketLayout, StreamLayout, FieldSpec, TranslatorConfig, TranslatorColumn,
                  ObservationSpec, FeatureComponent):
        out.append(f"`{model.__name__}`:\n\n" + table(["key", "type", "default", "meaning"],
                                                      _model_rows(model)))
    return "\n".join(out)


def code_classes() -> str:
    """The classes of a prefix-coded value, checked against the encoder's own classifier."""
    rows = []
    for c in (0, 1, 2, 3, 4, 12, CODE_CLASSES - 1):
        lo, hi = (0, 0) if c == 0 else (1 << (c - 1), (1 << c) - 1)
        got = prefix.classes(np.array([lo, hi], np.uint64)).tolist()
        if got != [c, c]:
            raise ValueError(f"class of {lo}..{hi} is {got}, the spec says {c}")
        rows.append([str(c), f"{lo}" if lo == hi else f"{lo} .. {hi}", str(max(c - 1, 0)),
                     "`0`" if c == 0 else f"`2^{c - 1} + mantissa`" if c > 1 else "`1`"])
    return table(["class", "zigzag values u", "mantissa bits", "u from the mantissa"], rows) + (
        f"\n{CODE_CLASSES} classes in all (0..{CODE_CLASSES - 1}); codewords of 1..{CODE_MAX_LEN} bits.\n")


#: The SI unit of each telemetry quantity, for the steps table.
_SI_UNITS = {"time": "s", "angle": "rad", "angular_velocity": "rad/s", "length": "m",
             "velocity": "m/s", "voltage": "V", "current": "A", "energy": "J", "dimensionless": ""}


def telemetry_steps() -> str:
    c = PacketConfig()
    rows = [["`time_s`", f"{c.time_step_s} s"], ["probabilities", f"{c.probability_step}"],
            ["observation (normalised)", f"{c.observation_step}"]]
    rows += [[f"telemetry, {q}", f"{v:.6g} {_SI_UNITS.get(q, '(SI)')}".strip()]
             for q, v in DEFAULT_TELEMETRY_STEP_SI.items()]
    return table(["values", "default step"], rows)


def files() -> str:
    from flight_bundle.downlink.journal import JOURNAL_FILE

    rows = [["outbox", "`<counter>_<apid>_<seq>.pkt`", "one packet; counter 9+ decimal digits, "
             "APID 3 lowercase hex digits, sequence count 5 decimal digits (e.g. "
             f"`{_packet_name(1, 0x100, 0)}`)"],
            ["outbox", "`.tmp-<name>`", "a packet being written (renamed when complete)"],
            *[["outbox", f"`{n}`", "encoder state slot (counts), written in turn"] for n in SLOT_FILES],
            ["outbox", f"`{JOURNAL_FILE}`", "write-ahead of the open window (rows and events queued since "
             "the last flush; read back at the next start, removed at a clean shutdown)"],
            ["bundle", f"`{CODES_FILE}`", "trained prefix codes `{field: [length per class]}`"]]
    return table(["where", "name", "content"], rows)


def _packet_name(file_no: int, apid: int, seq: int) -> str:
    from flight_bundle.downlink import encoder

    return encoder._packet_name(file_no, apid, seq)


# -- the worked example -----------------------------------------------------------------------

#: The worked example's prefix code for ``tlm.BATT_V`` (class 0: 1 bit, 1: 2, ... 4: 5, the rest 12).
EXAMPLE_CODE = (1, 2, 3, 4, 5) + (12,) * (CODE_CLASSES - 5)
EXAMPLE_VOLTS = (7.400, 7.402, 7.405, 7.404, 7.401, 7.399)
EXAMPLE_DRIFT = (0.8123, 0.7, 0.35, 0.2, 0.6, 0.9)
#: The example outbox's run id (a real outbox draws one at random) and mission epoch.
EXAMPLE_RUN_ID = 0x5EED0001
EXAMPLE_EPOCH = "2026-03-20T12:00:00+00:00"


def example_layout() -> PacketLayout:
    """One decision tier of six columns: a layout small enough to read by hand."""
    fields = (
        FieldSpec(name="cycle", key="cycle", unit="1", step=1, kind="int"),
        FieldSpec(name="time_s", key="time_s", unit="s", step=1e-3),
        FieldSpec(name="action", key="action_index", unit="1", step=1, kind="enum",
                  choices=(None, "drift", "charge")),
        FieldSpec(name="prob.drift", key="probs/drift", unit="1", step=1e-4),
        FieldSpec(name="prob.charge", key="probs/charge", unit="1", step=1e-4),
        FieldSpec(name="tlm.BATT_V", key="telemetry/BATT_V", unit="V", step=1e-3,
                  signal="battery_voltage", code=EXAMPLE_CODE),
    )
    return PacketLayout(mission="example", actions=("drift", "charge"),
                        streams=(StreamLayout(tier=0, apid=0x100, fields=fields),),
                        events_apid=0x100 + EVENTS_OFFSET, meta_apid=0x100 + META_OFFSET,
                        epoch_utc=EXAMPLE_EPOCH)


def example_records() -> list[dict]:
    return [{"time_s": 1000.0 + 10.0 * i, "cycle": i, "action_index": 0 if p > 0.5 else 1,
             "probs": {"drift": p, "charge": round(1.0 - p, 4)}, "telemetry": {"BATT_V": v},
             "observation": {}, "problems": []}
            for i, (v, p) in enumerate(zip(EXAMPLE_VOLTS, EXAMPLE_DRIFT, strict=True))]


def example_packets() -> dict[str, bytes]:
    """The outbox files the encoder writes for :func:`example_records`."""
    with tempfile.TemporaryDirectory() as tmp:
        enc = Encoder(PacketConfig(), Path(tmp), example_layout(), fsync=False, run_id=EXAMPLE_RUN_ID)
        for r in example_records():
            enc.add_decision(r)
        enc.close()
        return {p.name: p.read_bytes() for p in sorted(Path(tmp).iterdir()) if p.suffix == ".pkt"}


def example_tier_packet() -> tuple[str, bytes]:
    name, raw = next((n, b) for n, b in example_packets().items() if n.split("_")[1] == "100")
    return name, raw


def example_layout_json() -> str:
    layout = example_layout()
    return (f"Layout id `0x{layout.layout_id:08x}`, the CRC-32 of these "
            f"{len(layout.canonical_json().encode())} bytes:\n\n```json\n{layout.canonical_json()}\n```\n")


def _hexdump(raw: bytes) -> str:
    lines = [f"{i:04x}  " + " ".join(f"{b:02x}" for b in raw[i : i + 16]) for i in range(0, len(raw), 16)]
    return "```text\n" + "\n".join(lines) + "\n```\n"


def example_hex() -> str:
    name, raw = example_tier_packet()
    return f"`{name}`, {len(raw)} bytes:\n\n" + _hexdump(raw)


def example_fields() -> str:
    """The example packet's headers field by field, read with the wire module's structs."""
    _, raw = example_tier_packet()
    rows = []
    head = np.frombuffer(raw, wire.HEADER_FIELDS, count=1)[0]
    word, seq, length = (int(head[k]) for k in ("id", "sequence", "data_length"))
    rows.append(["0", "2", raw[0:2].hex(" "), "version, type, secondary header flag, APID",
                 f"{word >> 13}, {word >> 12 & 1}, {word >> 11 & 1}, 0x{word & 0x7FF:03x}"])
    rows.append(["2", "2", raw[2:4].hex(" "), "sequence flags, sequence count", f"{seq >> 14}, {seq & 0x3FFF}"])
    rows.append(["4", "2", raw[4:6].hex(" "), "packet data length", f"{length} ({length + 7} bytes in all)"])
    coarse, fine, version, layout_id, run_id = (int(head[k]) for k in _SECONDARY_NAMES)
    at = wire.PRIMARY_LEN
    for name, size, value in (("CUC coarse", 4, f"{coarse} s"), ("CUC fine", 2, f"{fine} / 65536 s"),
                              ("schema version", 1, str(version)), ("layout id", 4, f"0x{layout_id:08x}"),
                              ("run id", 4, f"0x{run_id:08x}")):
        rows.append([str(at), str(size), raw[at : at + size].hex(" "), name, value])
        at += size
    ud = raw[at:-wire.CRC_LEN]
    flags, k, first, records = (int(v) for v in np.frombuffer(ud, wire.TIER_HEADER_FIELDS, count=1)[0])
    for name, size, value in (("tier flags", 1, f"0x{flags:02x}"), ("thin_k", 2, str(k)),
                              ("window_first_cycle", 4, str(first)), ("window_records", 2, str(records))):
        rows.append([str(at), str(size), raw[at : at + size].hex(" "), name, value])
        at += size
    frame = ud[wire.TIER_HEADER.size :]
    rows.append([str(at), str(len(frame)), "...", "zstd frame", "the column body below"])
    at += len(frame)
    rows.append([str(at), "2", raw[at:].hex(" "), "CRC-16", f"0x{wire.crc16(raw[:at]):04x}"])
    return table(["offset", "bytes", "hex", "field", "value"], rows)


def example_body() -> str:
    _, raw = example_tier_packet()
    ud = raw[wire.PRIMARY_LEN + wire.SECONDARY_LEN : -wire.CRC_LEN]
    frame = ud[wire.TIER_HEADER.size :]
    body = wire.tier_decompressor().decompress(frame, max_output_size=1 << 16)
    return (f"The zstd frame ({len(frame)} bytes) decompresses to the {len(body)}-byte body:\n\n"
            + _hexdump(body))


def example_body_fields() -> str:
    """The example body part by part, annotated with what the encoder put there."""
    _, raw = example_tier_packet()
    frame = raw[wire.PRIMARY_LEN + wire.SECONDARY_LEN + wire.TIER_HEADER.size : -wire.CRC_LEN]
    body = wire.tier_decompressor().decompress(frame, max_output_size=1 << 16)
    layout = example_layout()
    fields = layout.streams[0].fields
    names = [f.name for f in fields]
    n, cols, flags = codec.BODY_HEAD.unpack_from(body)
    rows = [["0", body[:codec.BODY_HEAD.size].hex(" "), f"n = {n}, n_cols = {cols}, flags = {flags}"]]
    at = codec.BODY_HEAD.size
    kind = list(body[at : at + cols])
    by_id = {getattr(predict, k): k for k in PREDICTOR_NAMES if hasattr(predict, k)}
    rows.append([str(at), body[at : at + cols].hex(" "), "predictors: " + ", ".join(
        f"{c} {by_id[k]}" for c, k in zip(names, kind, strict=True))])
    at += cols
    wcode = list(body[at : at + cols])
    rows.append([str(at), body[at : at + cols].hex(" "), "widths (head/rest): " + ", ".join(
        f"{c} {w >> 4}/{w & 15}" for c, w in zip(names, wcode, strict=True))])
    at += cols
    for c, k in enumerate(kind):
        if k == predict.SINE:
            coef = int(np.frombuffer(body, codec.SINE_COEF, count=1, offset=at)[0])
            rows.append([str(at), body[at : at + 4].hex(" "),
                         f"{names[c]}: sinusoid coefficient {coef} (c = {coef / predict.SINE_ONE:.6f})"])
            at += 4
    h = min(codec.HEADS, n)
    for block, m, shift in (("head", h, 4), ("rest", n - h, 0)):
        for w in codec.WIDTHS[1:]:
            sel = [c for c in range(cols) if (wcode[c] >> shift) & 15 == codec.WIDTHS.index(w)]
            for b in range(w):
                for c in sel:
                    rows.append([str(at), body[at : at + m].hex(" "),
                                 f"{block} rows, {names[c]}: byte {b} of {w} of each zigzag residual"])
                    at += m
    ints, _ = codec.quantise(_example_matrix(), np.array([f.step for f in fields]))
    base = codec.head_base_matrix(codec.head_bases(fields), cols, np.array([wire.cuc_seconds(1000.0)]),
                                 np.array([0]))[0]
    _, u = codec.sent_residuals(ints, None, base)
    coded = [c for c in range(cols) if wcode[c] & 15 == prefix.CODED]
    bits = body[at:]
    if coded:
        rows.append([str(at), bits.hex(" "), "prefix-coded rest rows: " + "; ".join(
            f"{names[c]} zigzag {u[h:, c].tolist()}" for c in coded) + ", zero-padded to a byte"])
    return table(["body offset", "hex", "content"], rows)


def _example_matrix() -> np.ndarray:
    recs = example_records()
    return np.array([[r["cycle"], r["time_s"], r["action_index"] + 1, r["probs"]["drift"],
                      r["probs"]["charge"], r["telemetry"]["BATT_V"]] for r in recs])


def example_decoded() -> str:
    """The rows the project's decoder reads back from the example's outbox."""
    from pipeline.downlink.decode import decode

    got = decode(packets_in=list(example_packets().items()))
    df = got.decisions.drop("problems", "layout_id", "thin_k.t0")
    rows = [[f"{v:.10g}" if isinstance(v, float) else str(v) for v in r] for r in df.iter_rows()]
    return table([f"`{c}`" for c in df.columns], rows)


SECTIONS: dict[str, Callable[[], str]] = {
    "primary-header": primary_header,
    "secondary-header": secondary_header,
    "tier-header": tier_header,
    "body-head": body_head,
    "apids": apids,
    "predictors": predictors,
    "widths": widths,
    "specials": specials,
    "body-tail": body_tail,
    "crc": crc,
    "constants": constants,
    "layout-keys": layout_keys,
    "code-classes": code_classes,
    "steps": telemetry_steps,
    "files": files,
    "example-layout": example_layout_json,
    "example-hex": example_hex,
    "example-fields": example_fields,
    "example-body": example_body,
    "example-body-fields": example_body_fields,
    "example-decoded": example_decoded,
}


def render(text: str) -> str:
    """``text`` with every generated section rendered anew.

    Raises:
        KeyError: a section names no generator.
    """
    return SECTION.sub(lambda m: m[1] + "\n" + SECTIONS[m[2]]() + "\n" + m[4], text)


def main(argv: list[str]) -> int:
    text = DOC.read_text()
    new = render(text)
    missing = sorted(set(SECTIONS) - {m[2] for m in SECTION.finditer(text)})
    if missing:
        print(f"{DOC}: no section for {missing}", file=sys.stderr)
        return 1
    if "--check" in argv:
        return 0 if new == text else 1
    DOC.write_text(new)
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
