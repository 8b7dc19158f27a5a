"""Prefix-coded columns: the onboard code and packer, the ground's two readers of it, and what a
damaged stream does."""

from __future__ import annotations

import numpy as np
import pytest

from flight_bundle.downlink import codec, prefix, wire
from pipeline.downlink import prefix_codes as downlink_prefix
from pipeline.downlink.bodies import parse_bodies
from schemas.packet import CODE_CLASSES, CODE_MAX_LEN, FieldSpec


def _reference_decode(data: bytes, lengths, count: int) -> list[int]:
    """A bit-by-bit reader of ``count`` values of one column (the spec, not the fast path)."""
    bits = "".join(f"{b:08b}" for b in data)
    words = prefix.canonical(lengths)
    table = {format(int(w), f"0{n}b"): s for s, (w, n) in enumerate(zip(words, lengths, strict=True))}
    out, pos = [], 0
    for _ in range(count):
        word = ""
        while word not in table:
            word += bits[pos]
            pos += 1
        cls = table[word]
        m = max(cls - 1, 0)
        out.append(0 if cls == 0 else (1 << m) | (int(bits[pos:pos + m], 2) if m else 0))
        pos += m
    assert set(bits[pos:]) <= {"0"} and len(bits) - pos < 8  # zero padding to a byte
    return out


def test_classes_are_exact_bit_lengths_across_64_bits():
    u = np.array([0, 1, 2, 3, 4, 2**52 + 1, 2**53 - 1, 2**53, 2**53 + 1, 2**63 - 1, 2**63, 2**64 - 1], np.uint64)
    assert prefix.classes(u).tolist() == [int(x).bit_length() for x in u.tolist()]


def test_huffman_lengths_are_a_complete_prefix_code_within_the_longest_codeword():
    rng = np.random.default_rng(3)
    for counts in (np.ones(CODE_CLASSES), rng.integers(0, 10**6, CODE_CLASSES), 2.0 ** -np.arange(CODE_CLASSES),
                   np.r_[10**9, np.zeros(CODE_CLASSES - 1)]):
        L = np.array(downlink_prefix.huffman_lengths(counts))
        assert L.min() >= 1 and L.max() <= CODE_MAX_LEN
        assert np.sum(2.0 ** -L) == pytest.approx(1.0)  # complete: every window decodes
        words = prefix.canonical(L)
        as_bits = {format(int(w), f"0{n}b") for w, n in zip(words, L, strict=True)}
        assert len(as_bits) == CODE_CLASSES
        assert not any(a != b and b.startswith(a) for a in as_bits for b in as_bits)


def test_a_field_refuses_a_code_that_is_not_a_prefix_code():
    FieldSpec(name="x", key="x", unit="1", step=1.0, code=(7,) * 64 + (1,))
    with pytest.raises(ValueError, match="Kraft"):
        FieldSpec(name="x", key="x", unit="1", step=1.0, code=(1,) * CODE_CLASSES)
    with pytest.raises(ValueError, match="65 codeword lengths"):
        FieldSpec(name="x", key="x", unit="1", step=1.0, code=(1, 1))
    assert "code" not in FieldSpec(name="x", key="x", unit="1", step=1.0).model_dump()  # layout ids stay


def _columns(rng, rows):
    """Residual columns of every shape: noise of 1..40 bits, zeros, the extremes."""
    u = np.stack([rng.integers(0, 2**b, rows, dtype=np.uint64) for b in (1, 8, 13, 40)]
                 + [np.zeros(rows, np.uint64)], axis=1)
    u[0, 1] = np.uint64(2**64 - 1)
    u[-1, 2] = np.uint64(2**63)
    return u


def test_packed_bits_follow_the_spec():
    rng = np.random.default_rng(7)
    u = _columns(rng, 50)
    lengths = [np.array(downlink_prefix.huffman_lengths(np.bincount(prefix.classes(u[:, c]), minlength=CODE_CLASSES)))
               for c in range(u.shape[1])]
    def code(cols):
        return prefix.StreamCode(np.array(cols), np.stack([prefix.canonical(lengths[c]) for c in cols]),
                                 np.stack([lengths[c] for c in cols]))

    data = prefix.encode_columns(u, code(range(u.shape[1])))
    # one column after the other: decode them from one stream
    pos_bytes = 0
    got = []
    for c in range(u.shape[1]):
        one = prefix.encode_columns(u[:, c:c + 1], code([c]))
        got.append(_reference_decode(one, lengths[c], len(u)))
        pos_bytes += len(one)
    assert np.array_equal(np.array(got, np.uint64).T, u)
    assert len(data) <= pos_bytes  # the stream is padded once, not per column


def _coded_bodies(rng, packets, rows):
    """Bodies of a stream with prefix-coded columns and what went in."""
    cols = 5
    counts = np.ones(CODE_CLASSES)
    counts[:14] += 100
    code = downlink_prefix.huffman_lengths(counts)
    zeros = downlink_prefix.huffman_lengths(np.r_[1000.0, np.ones(CODE_CLASSES - 1)])  # class 0 is "0"
    fields = [FieldSpec(name=f"c{c}", key=f"c{c}", unit="1", step=1.0,
                        code=code if c in (1, 3) else zeros if c == 4 else ()) for c in range(cols)]
    codes = prefix.stream_codes(fields)
    mats = [np.cumsum(rng.integers(-3000, 3000, (rows, cols)), axis=0) for _ in range(packets)]
    mats[0][-1, 1], mats[0][-1, 3] = 2**61, -(2**61)  # residuals of 62-64 bits: the longest mantissas
    for m in mats:  # column 4 steps now and then: runs of zero residuals, of every length
        m[:, 4] = np.cumsum(np.where(rng.random(rows) < 0.15, rng.integers(-9, 9, rows), 0))
    items = [(wire.TIER_HEADER.pack(0, 1, 0, rows), 0.0, codec.encode_body(m, [], [], None, None, codes))
             for m in mats]
    return fields, mats, items


@pytest.mark.parametrize("rows", [3, 40])
def test_both_readers_give_the_encoders_integers(rows):
    rng = np.random.default_rng(rows)
    fields, mats, items = _coded_bodies(rng, 6, rows)
    bodies = [b for _, _, b in items]
    heads = np.array([list(h) for h, _, _ in items], np.int64)
    if rows > 3:  # (three rows: one rest row, its 64-bit residual cheaper as planes)
        assert all((np.frombuffer(b, np.uint8, 5, 10) & 15)[[1, 3, 4]].tolist() == [prefix.CODED] * 3 for b in bodies)
    tables = downlink_prefix.tables(fields)
    bulk, bad = parse_bodies(bodies, heads, np.zeros(len(bodies)), len(fields), (), tables)
    assert not bad
    assert np.array_equal(bulk.ints, np.concatenate(mats))


def test_a_cut_or_foreign_coded_body_is_damaged_by_name_and_the_rest_decode():
    rng = np.random.default_rng(11)
    fields, mats, items = _coded_bodies(rng, 4, 30)
    bodies = [b for _, _, b in items]
    heads = np.array([list(h) for h, _, _ in items], np.int64)
    tables = downlink_prefix.tables(fields)
    cut = list(bodies)
    cut[1] = bodies[1][: len(bodies[1]) - 40]  # inside the coded stream's bits
    bulk, bad = parse_bodies(cut, heads, np.zeros(4), len(fields), (), tables)
    assert [j for j, _ in bad] == [1] and "prefix-coded columns run past the end" in bad[0][1]
    assert np.array_equal(bulk.ints, np.concatenate([mats[0], mats[2], mats[3]]))
    # a layout without these codes cannot read them: damaged, never misread
    bulk, bad = parse_bodies(bodies, heads, np.zeros(4), len(fields), (), None)
    assert bulk is None and len(bad) == 4
    assert all("do not match the layout's prefix-coded columns" in why for _, why in bad)


def test_a_bundle_codes_file_that_is_not_codes_is_refused_by_name():
    from types import SimpleNamespace

    from flight_bundle.downlink import codes_for_bundle
    from schemas.errors import BundleError
    from schemas.packet import CODES_FILE

    assert codes_for_bundle(SimpleNamespace(files={})) == {}
    assert codes_for_bundle(SimpleNamespace(files={CODES_FILE: b'{"tlm.X": [1, 2]}'})) == {"tlm.X": [1, 2]}
    for raw in (b"[1, 2]", b'{"tlm.X": "12"}', b"not json"):
        with pytest.raises(BundleError, match=CODES_FILE):
            codes_for_bundle(SimpleNamespace(files={CODES_FILE: raw}))


def test_the_numpy_readers_bit_windows_read_every_offset_and_width():
    rng = np.random.default_rng(5)
    for n in (3, 9, 20):
        buf = rng.integers(0, 256, n, dtype=np.uint8)
        W = downlink_prefix.windows(buf)
        bits = "".join(f"{x:08b}" for x in buf) + "0" * 140  # zeros past the end
        at, nb = np.meshgrid(np.arange(n * 8 + 16), np.arange(64), indexing="ij")
        got = downlink_prefix._read_bits(W, at.ravel(), nb.ravel())
        pairs = zip(at.ravel().tolist(), nb.ravel().tolist(), strict=True)
        want = [int(bits[a:a + k], 2) if k else 0 for a, k in pairs]
        assert got.tolist() == want
