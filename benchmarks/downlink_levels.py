"""zstd level and dictionary size for the decision tiers' column bodies: bytes against time.

The same six-month lime rollout as ``benchmarks/downlink.py``: its column bodies (as the
encoder writes them, no dictionary) are compressed as bare tier frames at each level, with no
dictionary and with one trained as the bundle stage trains it (a 7-day twin rollout with
other seeds) at each dictionary size. Prints the payload bytes per record (frames only: no
headers, meta or CRC) and the compression CPU time per record (best of 3), the part of the
encode cost the level decides.

    .venv/bin/python benchmarks/downlink_levels.py --cache /tmp/dl182.pkl
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import zstandard
from downlink import encode, layout_of, lime_inputs, rollout

LEVELS = (3, 5, 7, 9, 12, 19)
SIZES = (4096, 8192, 16384, 65536)


def compressed(bodies, level: int, raw: bytes | None) -> tuple[float, float]:
    """(bytes, CPU seconds) of ``bodies`` as bare tier frames at ``level``, best of 3."""
    from flight_bundle.downlink import wire

    zdict = zstandard.ZstdCompressionDict(raw) if raw else None
    c = zstandard.ZstdCompressor(dict_data=zdict, compression_params=wire.tier_compression(level))
    best = float("inf")
    for _ in range(3):
        t = time.process_time()
        size = sum(len(c.compress(b)) for b in bodies)
        best = min(best, time.process_time() - t)
    return size, best


def main() -> None:
    from pipeline.downlink.tables import TRAIN_DAYS, train

    args, mission, records, plain = lime_inputs(argparse.ArgumentParser())
    layout = layout_of(mission, plain)
    tmp = Path(tempfile.mkdtemp(prefix="downlink-levels-"))
    training = rollout(mission, TRAIN_DAYS, seed0=1000, flown_by=args.flown_by)
    trainer, _, _ = encode(plain, layout, training, tmp / "train", collect=True)
    sent, _, _ = encode(plain, layout, records, tmp / "sent", collect=True)
    bodies = sent.collect_bodies
    n = len(records)
    print(f"{n} records, {len(bodies)} column bodies ({sum(map(len, bodies)) / n:.1f} B/record before zstd); "
          f"dictionaries trained on {len(trainer.collect_bodies)} bodies of a {TRAIN_DAYS:g}-day rollout")
    for level in LEVELS:
        size, cpu = compressed(bodies, level, None)
        row = [f"level {level:2d}: no dictionary {size / n:5.2f} B/record {cpu / n * 1e6:5.2f} us"]
        for kib in SIZES:
            raw = train(trainer.collect_bodies, level, kib)
            if raw is None:
                row.append(f"{kib >> 10} KiB: (too few bodies)")
                continue
            size, cpu = compressed(bodies, level, raw)
            row.append(f"{kib >> 10} KiB {size / n:5.2f} B {cpu / n * 1e6:5.2f} us")
        print(" | ".join(row), flush=True)
    print(f"load average {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
