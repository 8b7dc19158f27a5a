"""Would a per-column entropy coder beat zstd + the trained dictionary on the same packets?

Encodes the six-month lime rollout of ``benchmarks/downlink.py`` (same records, same layout,
same predictors) and, for every column body the encoder produced, compares payload bytes:

- zstd level 3 (and 19) with the dictionary the bundle would ship (trained as
  ``pipeline.downlink.tables`` trains it, on a 7-day twin rollout of other seeds);
- adaptive Rice coding of each column's zigzag residuals (head rows and the rest each with
  their best ``k``, one byte per column for it, escape to 64 raw bits past 24 in unary);
- a static model per column (trained on the same 7-day rollout): the residual's bit-length
  class coded at its trained probability (Laplace-smoothed, an ideal arithmetic coder), then
  its mantissa bits raw; and the same with the two bits below the leading one in the class
  (four sub-classes per bit length, two fewer raw bits): what a static coder of today's
  predictors could reach;
- a hybrid a flight computer could afford: the columns whose static model costs more than
  ``HYBRID_BITS`` bits a value in training (attitude, rates, GPS, battery) coded with a
  canonical prefix code of that model's classes (Huffman code lengths, a whole number of bits
  per value, mantissa bits raw, each body's bits rounded up to bytes), the rest of the body with
  those columns' byte planes left out compressed by zstd at the mission's level with a
  dictionary trained on the same reduced bodies (the prototype of wire schema 7's prefix codes,
  ``flight_bundle.downlink.prefix``, which code the rest rows only, inside the zstd frame:
  ``benchmarks/downlink.py`` measures them as a bundle ships them);
- the empirical entropy of each column within its packet, a bound no coder reaches (its
  tables would be free).

Every variant keeps the rest of the body (head, predictor codes, coefficients, specials,
strings) as it is; packet headers are the same for all and not counted.

    .venv/bin/python benchmarks/downlink_entropy.py [--cache /tmp/dl182.pkl]
"""

from __future__ import annotations

import os
from collections import defaultdict

import numpy as np
import zstandard
from downlink import (  # benchmarks/downlink.py, same records
    capture_bodies,
    layout_of,
    lime_inputs,
    rollout,
)

UNARY_CAP = 24
KS = np.arange(40, dtype=np.uint64)
# [bit/value] a column costlier than this in training gets the prefix code; agent-flown, the
# hybrid's payload at 0.5 / 1 / 2 / 4 / 6: 24.66 / 24.41 / 24.51 / 24.90 / 25.78 B/record
HYBRID_BITS = 1.0


def capture(config, layout, records):
    """(body, zigzag residuals) of every column body the encoder writes for ``records``."""
    from flight_bundle.downlink import wire

    return [(body, wire.zigzag(choice[1])) for body, choice, *_ in capture_bodies(config, layout, records)]


def planes_bytes(u) -> int:
    from flight_bundle.downlink import wire

    cols = u.shape[1]
    return sum(len(x) for blk in (u[:2], u[2:]) for x in wire._planes(blk, wire._widths(blk, cols)))


def rice_bits(x: np.ndarray) -> float:
    if not x.any():
        return 0.0
    q = (x[None, :] >> KS[:, None]).astype(np.float64)
    cost = np.minimum(q, UNARY_CAP).sum(axis=1) + len(x) * (KS + 1.0) + (q >= UNARY_CAP).sum(axis=1) * 64
    return float(cost.min())


def bit_class(u: np.ndarray) -> np.ndarray:
    b = np.zeros(u.shape, np.int64)
    nz = u > 0
    b[nz] = np.floor(np.log2(u[nz].astype(np.float64))).astype(np.int64) + 1
    return b


def fine_class(u: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sub-class (bit length ``b``, the ``SUB`` bits below the leading one) and the raw bits left."""
    raw = np.maximum(b - 1 - SUB, 0)
    top = np.where(b > 1, (u >> raw.astype(np.uint64)) & np.uint64((1 << SUB) - 1), 0).astype(np.int64)
    return b * (1 << SUB) + top, raw


SUB = 2
FINE = 66 << SUB


def without_columns(body: bytes, u: np.ndarray, drop: np.ndarray) -> bytes:
    """``body`` with the byte planes of the ``drop`` columns left out (their widths 0)."""
    from flight_bundle.downlink import predict, wire

    cols = u.shape[1]
    head = wire._BODY_HEAD.size
    kind = np.frombuffer(body, np.uint8, cols, head)
    nsine = int((kind == predict.SINE).sum())
    params = 24 if body[4] & 4 else 0
    start = head + 2 * cols + 4 * nsine + params
    end = start + planes_bytes(u)
    v = u.copy()
    v[:, drop] = 0
    h = min(wire.HEADS, len(v))
    hw, rw = wire._widths(v[:h], cols), wire._widths(v[h:], cols)
    widths = (wire._CODE_OF_WIDTH[rw] | wire._CODE_OF_WIDTH[hw] << 4).astype(np.uint8).tobytes()
    planes = b"".join([*wire._planes(v[:h], hw), *wire._planes(v[h:], rw)])
    return body[: head + cols] + widths + body[head + 2 * cols : start] + planes + body[end:]


def main() -> None:
    from flight_bundle.downlink import wire
    from pipeline.downlink import prefix_codes as downlink_prefix
    from pipeline.downlink.tables import TRAIN_DAYS, train

    args, mission, records, config = lime_inputs()
    layout = layout_of(mission, config)
    training = capture(config, layout, rollout(mission, TRAIN_DAYS, seed0=1000, flown_by=args.flown_by))
    zdict = zstandard.ZstdCompressionDict(train([b for b, _ in training], config.zstd_level))
    sent_as = f"zstd {config.zstd_level} + dictionary"  # the mission's level: as sent
    z3 = zstandard.ZstdCompressor(compression_params=wire.tier_compression(config.zstd_level), dict_data=zdict)
    z19 = zstandard.ZstdCompressor(compression_params=wire.tier_compression(19), dict_data=zdict)
    hist: dict[tuple, np.ndarray] = defaultdict(lambda: np.ones(66))
    fine: dict[tuple, np.ndarray] = defaultdict(lambda: np.full(FINE, 0.5))
    for _, u in training:
        b = bit_class(u)
        f, _ = fine_class(u, b)
        for blk, sl in (("head", slice(0, 2)), ("rest", slice(2, None))):
            for c in range(u.shape[1]):
                hist[(u.shape[1], c, blk)] += np.bincount(b[sl, c], minlength=66)[:66]
                fine[(u.shape[1], c, blk)] += np.bincount(f[sl, c], minlength=FINE)[:FINE]
    # the hybrid: which columns get the prefix code (by their static cost in training), its
    # code lengths, and a dictionary trained on the training bodies without those columns
    cost: dict[tuple, list[float]] = defaultdict(lambda: [0.0, 0.0])
    for _, u in training:
        b = bit_class(u)
        for c in range(u.shape[1]):
            for blk, sl in (("head", slice(0, 2)), ("rest", slice(2, None))):
                p = hist[(u.shape[1], c, blk)] / hist[(u.shape[1], c, blk)].sum()
                cost[(u.shape[1], c)][0] += float((-np.log2(p[b[sl, c]])).sum() + np.maximum(b[sl, c] - 1, 0).sum())
            cost[(u.shape[1], c)][1] += len(u)
    coded = {k for k, (bits, m) in cost.items() if m and bits / m > HYBRID_BITS}
    lengths = {k: np.array(downlink_prefix.huffman_lengths(v)) for k, v in hist.items()}  # as the bundle's codes

    def drop_of(u: np.ndarray) -> np.ndarray:
        return np.array([c for c in range(u.shape[1]) if (u.shape[1], c) in coded], np.int64)

    reduced = [without_columns(body, u, drop_of(u)) for body, u in training]
    zh = zstandard.ZstdCompressor(compression_params=wire.tier_compression(config.zstd_level),
                                  dict_data=zstandard.ZstdCompressionDict(train(reduced, config.zstd_level)))
    hybrid = f"hybrid: prefix code + zstd {config.zstd_level}"
    bodies = capture(config, layout, records)
    n = len(records)
    tot = dict.fromkeys((sent_as, "zstd 19 + dictionary", "adaptive Rice",
                         "static class model", "static fine model", hybrid, "entropy bound"), 0.0)
    for body, u in bodies:
        cols = u.shape[1]
        rest = len(body) - planes_bytes(u) - cols  # the body without residual bytes and widths
        tot[sent_as] += len(z3.compress(body))
        tot["zstd 19 + dictionary"] += len(z19.compress(body))
        rice = ent = static = static_fine = 0.0
        b = bit_class(u)
        f, raw = fine_class(u, b)
        for blk, sl in (("head", slice(0, 2)), ("rest", slice(2, None))):
            for c in range(cols):
                x = u[sl, c]
                if not len(x):
                    continue
                rice += rice_bits(x) + 8  # + its k byte
                _, cnt = np.unique(x, return_counts=True)
                ent += float(-(cnt * np.log2(cnt / cnt.sum())).sum())
                p = hist[(cols, c, blk)] / hist[(cols, c, blk)].sum()
                static += float((-np.log2(p[b[sl, c]])).sum() + np.maximum(b[sl, c] - 1, 0).sum())
                q = fine[(cols, c, blk)] / fine[(cols, c, blk)].sum()
                static_fine += float((-np.log2(q[f[sl, c]])).sum() + raw[sl, c].sum())
        drop = drop_of(u)
        bits = 0
        for c in drop.tolist():
            for blk, sl in (("head", slice(0, 2)), ("rest", slice(2, None))):
                bits += int(lengths[(cols, c, blk)][b[sl, c]].sum() + np.maximum(b[sl, c] - 1, 0).sum())
        tot[hybrid] += len(zh.compress(without_columns(body, u, drop))) + -(-bits // 8)
        tot["adaptive Rice"] += rest + rice / 8
        tot["static class model"] += rest + static / 8
        tot["static fine model"] += rest + static_fine / 8
        tot["entropy bound"] += rest + ent / 8
    print(f"{len(bodies)} column bodies of {n} records (the few beyond the packets sent are the "
          "encoder's discarded first tries at a packet's row count; every variant codes the same "
          "bodies); payload bytes per record (packet headers, ~1.2 B/record, not counted):")
    for k, v in tot.items():
        print(f"  {k:32s} {v / n:6.2f} B/record")
    names = {c: f.name for s in layout.streams for c, f in enumerate(s.fields) if (len(s.fields), c) in coded}
    print(f"  (the hybrid's prefix-coded columns, over {HYBRID_BITS:g} bits a value in training: "
          + ", ".join(sorted(names.values())) + ")")
    print(f"load average {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
