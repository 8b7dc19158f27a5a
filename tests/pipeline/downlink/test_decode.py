"""The ground decoder: round trip to declared precision, damaged input, gaps, thinning, fuzz."""

from __future__ import annotations

import json
import math

import numpy as np
import polars as pl
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from flight_bundle.downlink import Encoder, codec, wire
from pipeline.downlink.decode import decode, write_tables
from pipeline.downlink.frames import column_name
from schemas.packet import SCHEMA_VERSION, PacketConfig, build_layout

N = 150


def _record(i, obs, tr):
    return {
        "time_s": 300.0 * i + 0.123,
        "cycle": i,
        "action": ["drift", "charge", "desaturate"][i % 3],
        "action_index": i % 3,
        "probs": {"drift": 0.5 + 0.3 * math.sin(i / 7), "charge": 0.3, "desaturate": 0.2},
        "authority": "recommend",
        "approval": "pending" if i % 5 else "none",
        "observation": {n: math.sin(i / 40 + j) for j, n in enumerate(obs.names)},
        "telemetry": {c.column: 1000 * math.cos(i / 30 + j) for j, c in enumerate(tr.columns)},
        "problems": ["EPS_BATT_V: below valid range"] if i % 17 == 0 else [],
    }


#: Prefix codes for some columns of every tier (the ``coded`` outbox): a code fitted to
#: residuals of ~8 bits, one to ~1, and one whose small classes are rare (long codewords for
#: the probabilities' usual residuals: the chains hit every codeword length).
def _codes():
    from flight_bundle.downlink import prefix
    from pipeline.downlink import prefix_codes as downlink_prefix

    classes = np.arange(prefix.CLASSES)
    wide = downlink_prefix.huffman_lengths(np.exp(-0.5 * (classes - 8.0) ** 2))
    narrow = downlink_prefix.huffman_lengths(2.0 ** -classes)
    odd = downlink_prefix.huffman_lengths(np.where(classes > 10, 1.0, 1e-6))
    return {"prob.drift": odd, "prob.charge": narrow, "obs.sigma_BN[0]": wide, "obs.r_BN_N[2]": narrow,
            "tlm.RW1_SPEED": wide, "tlm.GPS_POS_X": wide, "tlm.EPS_BATT_V": narrow}


@pytest.fixture(scope="module", params=["plain", "coded"])
def sent(lime, tmp_path_factory, request):
    """An outbox of N records (3 windows) plus the records that went in; ``coded``: with
    prefix codes for some columns (:func:`_codes`)."""
    out = tmp_path_factory.mktemp("outbox")
    config = PacketConfig(max_packet_bytes=512, pass_interval_s=300.0 * 60)
    layout = build_layout(config, lime.observation_spec, lime.action_spec,
                          lime.translator_config, mission="lime",
                          codes=_codes() if request.param == "coded" else None)
    enc = Encoder(config, out, layout, fsync=False)
    records = [_record(i, lime.observation_spec, lime.translator_config) for i in range(N)]
    records[3]["telemetry"]["RW1_SPEED"] = float("nan")
    records[4]["telemetry"].pop("EPS_BATT_I")
    records[5]["telemetry"]["GPS_POS_X"] = 1e300
    records[7]["telemetry"]["RW2_SPEED"] = None  # missing, not NaN
    records[6]["action"] = records[6]["action_index"] = records[6]["authority"] = None
    for i, r in enumerate(records):
        enc.add_decision(r)
        if i % 50 == 0:
            enc.add_event({"time_s": r["time_s"], "kind": "health", "detail": {"cycle": i}})
    enc.close()
    files = sorted(out.glob("*.pkt"))
    return layout, records, [(f.name, f.read_bytes()) for f in files]


def test_every_value_comes_back_within_its_declared_precision(sent):
    layout, records, files = sent
    d = decode(packets_in=files)
    assert d.damaged == [] and d.gaps == [] and d.decisions.height == N
    df = d.decisions.sort("cycle")
    for stream in layout.streams:
        for f in stream.fields:
            if f.key == "basis":  # how the row was sent, not a record field
                continue
            col = df[column_name(f)]
            where, _, sub = f.key.partition("/")
            for i, r in enumerate(records):
                want = r[where].get(sub) if sub else r[where if f.key != "action_index" else "action"]
                got = col[i]
                if f.kind == "enum" or f.kind == "int":
                    assert got == want, (f.name, i)
                elif want is None:
                    assert got is None, (f.name, i)
                elif not math.isfinite(want) or abs(want / f.step) > 2**62:
                    assert got == want or (math.isnan(want) and math.isnan(got)), (f.name, i)
                else:
                    assert abs(got - want) <= f.step / 2 * (1 + 1e-9), (f.name, i, got, want)
    assert df["problems"][0].to_list() == ["EPS_BATT_V: below valid range"]
    assert df["problems"][1].to_list() == []
    assert d.events["kind"].to_list() == ["health"] * 3
    assert json.loads(d.events["detail"][1]) == {"cycle": 50}


def test_units_in_column_names_and_sidecar(sent, tmp_path):
    d = decode(packets_in=sent[2])
    assert "tlm.RW1_SPEED [rpm]" in d.decisions.columns
    assert "obs.battery_charge_fraction [1]" in d.decisions.columns
    paths = write_tables(d, tmp_path / "down.parquet")
    back = pl.read_parquet(paths["decisions"])
    assert back.height == N and "time [s]" in back.columns
    side = json.loads(paths["schema"].read_text())
    units = {c["name"]: c["unit"] for c in side["columns"]}
    assert units["tlm.RW1_SPEED [rpm]"] == "rpm"
    assert pl.read_parquet(paths["events"]).height == 3



def test_decoding_and_writing_the_tables_do_not_import_pandas(sent, tmp_path):
    """``pa.array`` imports pandas (a quarter of a second of every decode command): the decoder
    builds its Arrow arrays from buffers instead. Checked in a fresh interpreter."""
    import subprocess
    import sys

    box = tmp_path / "outbox"
    box.mkdir()
    for name, data in sent[2]:
        (box / name).write_bytes(data)
    code = ("import sys; from pathlib import Path; from pipeline.downlink.decode import decode, write_tables; "
            f"d = decode([Path({str(box)!r})]); write_tables(d, Path({str(tmp_path / 'd.parquet')!r})); "
            "assert d.decisions.height and d.decisions['problems'].list.len().sum(); "
            "print('pandas' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False", out.stderr[-2000:]

def test_damage_is_reported_by_reason_and_intact_packets_survive(sent):
    layout, _, files = sent
    tier = [(n, b) for n, b in files if f"_{layout.streams[2].apid:03x}_" in n]
    flipped = bytearray(tier[1][1])
    flipped[30] ^= 0x10
    newer = bytearray(tier[3][1])
    newer[6 + 6] = SCHEMA_VERSION + 1
    newer[-2:] = wire.crc16(newer[:-2]).to_bytes(2, "big")
    foreign = wire.frame(0x7F0, 3, 0.0, 1234, b"hello")
    damaged = {tier[1][0]: bytes(flipped), tier[2][0]: tier[2][1][:40],
               tier[3][0]: bytes(newer)}
    inputs = [(n, damaged.get(n, b)) for n, b in files] + [("dup", tier[4][1]), ("x", foreign)]
    d = decode(packets_in=inputs[::-1])  # reordered too
    reasons = sorted(x.reason.split(":")[0].split(" (")[0] for x in d.damaged)
    assert reasons == ["CRC mismatch", "foreign APID 0x7f0", f"schema version {SCHEMA_VERSION + 1}"
                       f" is newer than this decoder's {SCHEMA_VERSION}; upgrade the ground "
                       "software", "truncated"]
    assert d.duplicates == 1
    assert [(g.apid, g.missing) for g in d.gaps] == [(layout.streams[2].apid, 3)]
    tlm = d.decisions.filter(pl.col("tlm.RW2_SPEED [rpm]").is_not_null()).height
    assert d.decisions.height == N  # tier 0 intact: every decision is there
    assert tlm < N


def test_thinning_is_listed(lime, tmp_path):
    def run(budget, out):
        config = PacketConfig(byte_budget_per_pass=budget)
        layout = build_layout(config, lime.observation_spec, lime.action_spec,
                              lime.translator_config)
        enc = Encoder(config, out, layout, fsync=False)
        for i in range(40):
            enc.add_decision(_record(i, lime.observation_spec, lime.translator_config))
        return enc.flush().bytes

    needed = run(10**6, tmp_path / "full")
    run(int(needed * 0.85), tmp_path)
    d = decode(sorted(tmp_path.glob("*.pkt")))
    assert decode([tmp_path / "full"]).thinning == []
    by_tier = {t.tier: t for t in d.thinning}
    assert 2 in by_tier and by_tier[2].k > 1 and by_tier[2].thinned > 0
    assert by_tier[2].window_records == 40
    assert d.decisions.height == 40  # tier 0 untouched


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_fuzz_never_crashes_and_recovers_every_intact_packet(sent, data):
    layout, _, files = sent
    stream = b"".join(b for _, b in files)
    bounds = np.cumsum([0] + [len(b) for _, b in files])
    damage = bytearray(stream)
    hit = set()
    for _ in range(data.draw(st.integers(0, 8))):
        pos = data.draw(st.integers(0, len(damage) - 1))
        damage[pos] ^= 1 << data.draw(st.integers(0, 7))
        hit.add(int(np.searchsorted(bounds, pos, side="right")) - 1)
    cut = data.draw(st.integers(len(damage) // 2, len(damage)))
    damage = damage[:cut]
    dup_at = data.draw(st.integers(0, len(files) - 1))
    pieces = [bytes(damage), files[dup_at][1]]
    d = decode(packets_in=[("stream", pieces[0]), ("dup", pieces[1])], layouts=[layout])
    intact = [i for i in range(len(files)) if i not in hit and bounds[i + 1] <= cut]
    got = {(p.apid, p.seq) for p in _intact_keys(pieces)}
    cycles = set(d.decisions["cycle"].to_list()) if d.decisions.height else set()
    tier0 = f"_{layout.streams[0].apid:03x}_"
    for i in intact:
        assert _key(files[i][1]) in got
        if tier0 in files[i][0]:  # its decisions are in the table
            alone = decode(packets_in=[files[i]], layouts=[layout])
            assert set(alone.decisions["cycle"].to_list()) <= cycles


def _key(data):
    from spacepackets.ccsds.spacepacket import SpacePacketHeader

    h = SpacePacketHeader.unpack(data)
    return h.apid, h.seq_count


def _intact_keys(pieces):
    from pipeline.downlink.packets import split_packets

    for i, data in enumerate(pieces):
        yield from split_packets(str(i), data)[0]


def _bodies(items):
    """(bodies, tier headers, times) of ``(tier header bytes, time, body)`` items, as
    :func:`pipeline.downlink.decode.parse_bodies` takes them."""
    heads = np.array([list(h) for h, _, _ in items], np.int64)
    return [b for _, _, b in items], heads, np.array([t for _, t, _ in items])


def _predictor_stream(n):
    """Integer columns for every predictor, beside probabilities, an action, attitude angles,
    a position and a sun sensor consistent with the attitude."""
    from flight_bundle.translator import dcm_from_rpy_columns
    from schemas.packet import FieldSpec, StreamLayout

    rng = np.random.default_rng(n)
    t = np.arange(n)
    cols = [
        np.full(n, 7),  # constant
        1000 + 300 * t,  # straight line
        np.rint(6.9e6 * np.sin(0.33 * t + 0.2)).astype(np.int64),  # orbit-like sinusoid
        rng.integers(-2**40, 2**40, n),  # noise, wide
        rng.integers(-3, 4, n),  # noise, narrow
        np.where(t % 2 == 0, 2**62 - 1, -(2**62) + 1),  # extremes: residuals overflow int64
    ]
    p = rng.dirichlet([1, 1, 1], n)
    q_p = np.rint(p / 1e-3).astype(np.int64)
    rpy = rng.uniform(-np.pi / 2, np.pi / 2, (n, 3))
    q_a = np.rint(np.degrees(rpy) / 0.01).astype(np.int64)
    u = 1.1 * t
    r = 6900e3 * np.stack([np.cos(u), np.sin(u), np.zeros(n)], axis=1)
    q_r = np.rint(r / 1e3 / 0.01).astype(np.int64)
    s_n = np.array([0.6, 0.8, 0.0])
    bn = np.stack(dcm_from_rpy_columns(*np.radians(q_a * 0.01).T), axis=-1).reshape(-1, 3, 3)
    sun = np.einsum("rij,j->ri", bn, s_n)
    q_s = np.rint(sun / 1e-3).astype(np.int64)
    ints = np.column_stack([*cols, q_p, np.argmax(q_p, axis=1) + 1, q_a, q_r, q_s]).astype(np.int64)
    f = [FieldSpec(name=f"c{j}", key=f"telemetry/c{j}", unit="1", step=1.0) for j in range(6)]
    f += [FieldSpec(name=f"prob.{a}", key=f"probs/{a}", unit="1", step=1e-3) for a in "abc"]
    f += [FieldSpec(name="action", key="action_index", unit="1", step=1, kind="enum",
                    choices=(None, "a", "b", "c"))]
    f += [FieldSpec(name=f"att{a}", key=f"telemetry/att{a}", unit="deg", step=0.01,
                    signal=f"attitude_rpy[{a}]", si_factor=np.pi / 180) for a in range(3)]
    f += [FieldSpec(name=f"pos{a}", key=f"telemetry/pos{a}", unit="km", step=0.01,
                    signal=f"r_BN_N[{a}]", si_factor=1e3) for a in range(3)]
    f += [FieldSpec(name=f"sun{a}", key=f"telemetry/sun{a}", unit="1", step=1e-3,
                    signal=f"sun_B[{a}]") for a in range(3)]
    return ints, StreamLayout(tier=0, apid=0x100, fields=tuple(f))


def test_batched_headers_agree_with_the_per_file_reader(sent):
    """The one-pass reader (headers of every file as arrays) finds the same packets as
    :func:`split_packets`, in input order, and leaves damaged or concatenated files to it."""
    from pipeline.downlink.packets import read_packets, split_packets

    files = list(sent[2])
    flipped = bytearray(files[2][1])
    flipped[20] ^= 4
    files[2] = (files[2][0], bytes(flipped))
    files[3] = (files[3][0], files[3][1] + files[4][1])  # two packets in one file
    files.append(("short", files[5][1][:10]))
    want = [p for name, data in files for p in split_packets(name, data)[0]]
    table, damaged = read_packets(files)
    assert [table.packet(j) for j in range(len(table))] == want  # in input order
    assert [d.source for d in damaged] == [files[2][0], "short"]


@pytest.mark.parametrize("n", [1, 2, 3, 4, 57])
def test_every_predictor_round_trips_exactly(n):
    """Every predictor (and extremes) decodes to the same integers, packets of one stream
    decoded together; on a long packet each column's own predictor is the one chosen."""
    import zstandard

    from flight_bundle.downlink import predict
    from pipeline.downlink.bodies import parse_bodies

    ints, stream = _predictor_stream(n)
    items = []
    for part in (ints, ints[::-1].copy(), ints[: max(1, n // 2)]):  # parsed together
        body = codec.encode_body(part, [], [])
        ud = wire.TIER_HEADER.pack(0, 1, 0, n) + zstandard.ZstdCompressor().compress(body)
        items.append((ud[: wire.TIER_HEADER.size], 0.0, body))
    want = np.concatenate([ints, ints[::-1], ints[: max(1, n // 2)]])
    bulk, bad = parse_bodies(*_bodies(items), len(stream.fields))
    assert bad == []
    assert np.array_equal(bulk.ints, want)
    if n == 57:
        kind, _, coef = codec.residuals(ints)
        # a straight line is the sinusoid of c = 2: q[i] - (2 q[i-1] - q[i-2]) = 0
        assert kind[:3].tolist() == [predict.OFFSET, predict.SINE, predict.SINE]
        assert coef[1] == 2 * predict.SINE_ONE



@pytest.mark.parametrize("n", [1, 2, 72])
def test_time_and_cycle_heads_are_sent_against_the_packet_headers(n):
    """The first time and cycle of a packet are sent as their offset from the secondary
    header's time and the tier header's window first cycle: the head bytes shrink, and both
    decode paths give the integers back, whatever the offset (a clock that disagrees with the
    header, a thinned window's later packet)."""
    import zstandard

    from pipeline.downlink.bodies import parse_bodies
    from schemas.packet import FieldSpec

    fields = (FieldSpec(name="cycle", key="cycle", unit="1", step=1, kind="int"),
              FieldSpec(name="time_s", key="time_s", unit="s", step=1e-3),
              FieldSpec(name="tlm.T_MS", key="telemetry/T_MS", unit="ms", step=1.0, signal="time",
                        si_factor=1e-3),
              FieldSpec(name="tlm.X", key="telemetry/X", unit="1", step=1.0))
    bases = codec.head_bases(fields)
    assert bases == ((0, 0.0), (1, 1e-3), (2, 1e-3))
    items, want = [], []
    for j, (t0, cycle0, wfc) in enumerate([(1.5e7 + 0.3, 50_000, 50_000), (1.6e7, 7, 3),
                                           (2.0e7, 9_000_000, 0)]):
        t = t0 + 300.0 * np.arange(n)
        ints = np.column_stack([cycle0 + np.arange(n), np.rint(t / 1e-3), np.rint(t * 1e3 + 5.0),
                                np.arange(n) % 3]).astype(np.int64)
        base = codec.head_base_matrix(bases, 4, np.array([wire.cuc_seconds(t0)]), np.array([wfc]))[0]
        body = codec.encode_body(ints, [], [], None, base)
        if j == 0:
            assert len(body) < len(codec.encode_body(ints, [], [])) - 8
        ud = wire.TIER_HEADER.pack(0, 1, wfc, n) + zstandard.ZstdCompressor().compress(body)
        items.append((ud[: wire.TIER_HEADER.size], wire.cuc_seconds(t0), body))
        want.append(ints)
    bulk, bad = parse_bodies(*_bodies(items), 4, bases)
    assert bad == [] and np.array_equal(bulk.ints, np.concatenate(want))
    wrong, _ = parse_bodies(*_bodies(items), 4)  # the bases are needed
    assert not np.array_equal(wrong.ints, np.concatenate(want))

def test_special_cells_and_texts_are_read_and_damage_to_them_is_named():
    """Special cells (missing, NaN, inf, raw doubles) and texts of several packets are read as
    one set of arrays; a body whose cells run past its end, or name a row it does not have, is
    reported by reason and the others decode."""
    from pipeline.downlink.bodies import parse_bodies

    ints = np.arange(12, dtype=np.int64).reshape(4, 3)
    cells = [[(1, 2, codec.MISSING, 0.0), (3, 0, codec.RAW, 1e300), (0, 1, codec.RAW, -2.5)],
             [], [(2, 2, codec.POS_INF, 0.0), (2, 1, codec.RAW, 7.25)]]
    texts = [[[1, ["a problem"]]], [[0, ["b"]], [3, ["c", "d"]]], []]
    bodies = [codec.encode_body(ints, c, t) for c, t in zip(cells, texts, strict=True)]
    items = [(wire.TIER_HEADER.pack(0, 1, 0, 4), 0.0, b) for b in bodies]
    bulk, bad = parse_bodies(*_bodies(items), 3)
    assert bad == []
    j, r, c, code, v = bulk.specials
    assert j.tolist() == [0, 0, 0, 2, 2] and r.tolist() == [1, 3, 0, 2, 2] and c.tolist() == [2, 0, 1, 2, 1]
    assert code.tolist() == [codec.MISSING, codec.RAW, codec.RAW, codec.POS_INF, codec.RAW]
    assert v[[1, 2, 4]].tolist() == [1e300, -2.5, 7.25] and np.isnan(v[[0, 3]]).all()
    assert bulk.strings == [(0, texts[0]), (1, texts[1])]
    cut = bodies[0][: len(bodies[0]) - len(json.dumps(texts[0], separators=(",", ":"))) - 4 - 9]
    outside = codec.encode_body(ints, [(4, 0, codec.NAN, 0.0)], [])  # row 4 of a 4-row body
    items = [(wire.TIER_HEADER.pack(0, 1, 0, 4), 0.0, b) for b in (cut, bodies[1], outside, bodies[2])]
    bulk, bad = parse_bodies(*_bodies(items), 3)
    assert sorted(bad) == [(0, "payload damaged: its special cells run past the end of the body"),
                           (2, "payload damaged: a special cell lies outside the body")]
    assert bulk.n.tolist() == [4, 4] and bulk.specials[0].tolist() == [1, 1]
    assert np.array_equal(bulk.ints, np.concatenate([ints, ints]))


def _consistent_records(lime, n):
    """Records whose observation is the translator's own output for their telemetry."""
    from flight_bundle.translator import Translator

    tr = Translator(lime.translator_config, lime.observation_spec)
    out = []
    for i in range(n):
        tlm = {
            "TIME_S": 300.0 * i, "ADCS_EST_ROLL": 40 * math.sin(i / 5), "ADCS_EST_PITCH": 20.0,
            "ADCS_EST_YAW": -30 + i, "ADCS_RATE_X": 0.01 * i, "ADCS_RATE_Y": -0.02,
            "ADCS_RATE_Z": 0.003, "GPS_POS_X": 6900 * math.cos(i / 3), "GPS_POS_Y": 6900 * math.sin(i / 3),
            "GPS_POS_Z": 10.0, "GPS_VEL_X": -7.6 * math.sin(i / 3), "GPS_VEL_Y": 7.6 * math.cos(i / 3),
            "GPS_VEL_Z": 0.1, "RW1_SPEED": 100.0 * i, "RW2_SPEED": -2000.0, "RW3_SPEED": 5.0,
            "EPS_BATT_V": 7.6 + 0.01 * math.sin(i), "EPS_BATT_I": 300.0, "EPS_BATT_DIR": -1.0,
            "CSS_SUN_X": 0.0, "CSS_SUN_Y": 0.0, "CSS_SUN_Z": 0.0,
        }
        obs = tr.translate(tlm).observation
        out.append({"time_s": 300.0 * i, "cycle": i, "action": "drift", "action_index": 0,
                    "probs": {"drift": 0.8, "charge": 0.1, "desaturate": 0.1},
                    "authority": "recommend", "approval": "pending",
                    "observation": dict(zip(lime.observation_spec.names, obs.tolist(), strict=True)),
                    "telemetry": tlm, "problems": []})
    return out


def _obs_worst(lime, records, df):
    worst = 0.0
    for name in lime.observation_spec.names:
        got = df[f"obs.{name} [1]"].to_numpy()
        want = np.array([r["observation"][name] for r in records])
        worst = max(worst, float(np.max(np.abs(got - want))))
    return worst


def test_observation_is_sent_as_a_residual_and_in_full_when_telemetry_is_thinned(lime, tmp_path):
    records = _consistent_records(lime, 40)

    def run(out, **kw):
        config = PacketConfig(**kw)
        layout = build_layout(config, lime.observation_spec, lime.action_spec,
                              lime.translator_config, mission="lime")
        enc = Encoder(config, out, layout, fsync=False)
        for r in records:
            enc.add_decision(r)
        report = enc.flush()
        return layout, report, [(f.name, f.read_bytes()) for f in sorted(out.glob("*.pkt"))]

    layout, report, files = run(tmp_path / "resid")
    _, _, plain = run(tmp_path / "plain", observation_residual=False)
    obs_apid = f"_{layout.streams[1].apid:03x}_"
    frame = wire.OVERHEAD + wire.TIER_HEADER.size  # the fixed bytes of every packet
    size = {name: sum(len(b) - frame for n, b in fs if obs_apid in n) for name, fs in
            (("resid", files), ("plain", plain))}
    assert size["resid"] < size["plain"] / 3  # consistent observations cost next to nothing
    d = decode(packets_in=files)
    df = d.decisions.sort("cycle")
    assert df["obs.basis"].to_list() == [1] * 40 and d.observation_unrecoverable == 0
    assert _obs_worst(lime, records, df) <= 1e-4 / 2 * (1 + 1e-9)
    # telemetry lost in transit: those observations are null and counted, never invented
    tlm_apid = f"_{layout.streams[2].apid:03x}_"
    lost = decode(packets_in=[(n, b) for n, b in files if tlm_apid not in n])
    assert lost.observation_unrecoverable == 40
    assert lost.decisions["obs.battery_charge_fraction [1]"].null_count() == 40
    # telemetry thinned by the budget: the rows without it carry their observation in full
    total = sum(len(b) for _, b in files)
    tlm_bytes = sum(len(b) for n, b in files if tlm_apid in n)
    layout, report, thin = run(tmp_path / "thin", byte_budget_per_pass=total - tlm_bytes // 8)
    k2, k1 = (report.thin_k[layout.streams[t].apid] for t in (2, 1))
    assert k2 > 1 and k2 >= k1 and report.thin_k[layout.streams[0].apid] == 1
    d = decode(packets_in=thin)
    df = d.decisions.sort("cycle")
    assert df.height == 40  # tier 0 untouched
    sent = df.filter(pl.col("obs.basis").is_not_null())  # rows tier 1 kept
    assert sent["cycle"].to_list() == list(range(0, 40, k1))
    # residuals only where the telemetry was kept, or the window in full when that is smaller
    # (rows alternating between residual and full values spoil the predictors)
    assert sent["obs.basis"].to_list() in ([int(c % k2 == 0) for c in sent["cycle"]],
                                           [0] * sent.height)
    kept = [records[c] for c in sent["cycle"]]
    assert _obs_worst(lime, kept, sent) <= 1e-4 / 2 * (1 + 1e-9)
    assert d.observation_unrecoverable == 0


def test_odd_cells_in_a_window_decode_as_missing_and_the_rest_intact(lime, tmp_path):
    """The encoder converts a window's rows in one go; a text, an unknown or unhashable enum
    value, or a telemetry that is not a mapping makes only those cells missing."""
    config = PacketConfig(max_packet_bytes=4096, pass_interval_s=300.0 * 60)
    layout = build_layout(config, lime.observation_spec, lime.action_spec,
                          lime.translator_config, mission="lime")
    enc = Encoder(config, tmp_path, layout, fsync=False)
    records = [_record(i, lime.observation_spec, lime.translator_config) for i in range(20)]
    records[2]["telemetry"]["RW1_SPEED"] = "fast"
    records[3]["telemetry"]["RW1_SPEED"] = "12.5"  # a number as text reads as the number
    records[4]["authority"] = "bogus"
    records[5]["approval"] = ["not", "hashable"]
    records[6]["telemetry"] = ["not", "a", "mapping"]
    records[7]["telemetry"]["RW2_SPEED"] = True
    for r in records:
        enc.add_decision(r)
    enc.close()
    df = decode([tmp_path]).decisions.sort("cycle")
    assert df.height == 20
    rw1, rw2 = df["tlm.RW1_SPEED [rpm]"], df["tlm.RW2_SPEED [rpm]"]
    assert rw1[2] is None and abs(rw1[3] - 12.5) < 0.05 and abs(rw2[7] - 1.0) < 0.05
    assert df["authority"][4] is None and df["approval"][5] is None
    assert df["authority"][5] == "recommend" and df["approval"][4] == "pending"
    assert all(df[f"tlm.{c.column} [{c.unit or '1'}]"][6] is None for c in lime.translator_config.columns
               if f"tlm.{c.column} [{c.unit or '1'}]" in df.columns)
    for i in (0, 1, 8, 19):  # the ordinary rows of the same window are untouched
        want = records[i]["telemetry"]["RW1_SPEED"]
        assert abs(rw1[i] - want) <= 0.05 + 1e-9


