"""Where the ground decoder's time goes: the time of its parts on the six-month lime packets.

Encodes the rollout of ``benchmarks/downlink.py`` (``--cache``) with the prefix codes and the
dictionary a bundle ships (trained as the bundle stage trains them), then decodes the packets ``--runs`` times with
timers around the decoder's parts (module functions of ``pipeline.downlink.decode``, its numba kernels,
the re-derivation and every zstd call) and prints the parts of the fastest run, in wall time
(``perf_counter``: CPU-time clocks cost ~1 us a call, too much for the 2,191 zstd calls; the
fastest of several runs is the one the machine's load disturbed least). The timers still cost
~0.1 us a call: parts called per packet read a little high.

    .venv/bin/python benchmarks/downlink_decode_sections.py [--cache /tmp/dl182.pkl] [--plain]
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import tempfile
import time
import types
from collections import defaultdict
from pathlib import Path

import zstandard
from downlink import (  # benchmarks/downlink.py, same records
    encode,
    layout_of,
    lime_inputs,
    train_shipped,
)

PARTS = ("read_packets", "_read_meta", "unique", "_decompress", "_parse_bodies", "_stream_rows",
         "_restore_observation", "_rows_frame", "_column", "_events", "sequence_gaps", "_in_order")
INSIDE = {"decode_bucket": "_parse_bodies", "prefix_bucket": "_parse_bodies", "half_trig": "_parse_bodies",
          "relations": "_parse_bodies",
          "restore_add": "_restore_observation", "derive_columns": "_restore_observation",
          "_column": "_rows_frame", "zstd": "_decompress"}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=9)
    ap.add_argument("--plain", action="store_true", help="packets without the codes and the dictionary")
    args, mission, records, plain = lime_inputs(ap)

    import flight_bundle.downlink.derive as derive
    import pipeline.downlink.decode as dl
    import pipeline.downlink.kernel as dk
    from flight_bundle.downlink import dictionary_id

    config = dl.packet_config_for(mission)
    layout = layout_of(mission, plain)
    tmp = Path(tempfile.mkdtemp(prefix="decode-sections-"))
    dictionaries: list[bytes] = []
    if args.plain:
        _, _, files = encode(plain, layout, records, tmp / "plain")
    else:
        shipped, codes, _ = train_shipped(mission, plain, args.flown_by)
        dictionaries = [shipped]
        ship = layout_of(mission, config, dictionary_id(shipped), codes)
        _, _, files = encode(config, ship, records, tmp / "shipped", dictionary=shipped)

    acc: dict[str, float] = defaultdict(float)

    def timed(name, fn):
        def wrapper(*a, **k):
            c = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                acc[name] += time.perf_counter() - c
        return wrapper

    class Timed:  # a zstd decompressor whose decompress calls are timed
        def __init__(self, inner):
            self.inner = inner

        def decompress(self, *a, **k):
            c = time.perf_counter()
            try:
                return self.inner.decompress(*a, **k)
            finally:
                acc["zstd"] += time.perf_counter() - c

    for name in PARTS:
        if getattr(dl, name, None) is not None:
            setattr(dl, name, timed(name, getattr(dl, name)))
    compiled = dk.kernels()  # the compiled path, its kernels timed too
    if compiled is not None:
        dk._LOADED[0] = dataclasses.replace(compiled, **{
            k: timed(k, getattr(compiled, k)) for k in ("decode_bucket", "prefix_bucket", "relations", "restore_add")})
    dl.half_trig = timed("half_trig", dl.half_trig)
    derive.Deriver.derive_columns = timed("derive_columns", derive.Deriver.derive_columns)
    # every ZstdDecompressor the decoder makes (plain, with a dictionary, meta, events) is timed
    shim = types.SimpleNamespace(**{k: getattr(zstandard, k) for k in dir(zstandard) if not k.startswith("__")})
    shim.ZstdDecompressor = lambda *a, **k: Timed(zstandard.ZstdDecompressor(*a, **k))
    dl.zstandard = shim
    tier = dl.wire.tier_decompressor  # the decision tiers' bare frames
    dl.wire.tier_decompressor = lambda *a, **k: Timed(tier(*a, **k))

    dl.decode(packets_in=files[:50], dictionaries=dictionaries, kernels=True)  # warm: imports, numba's cache
    best: tuple[float, dict[str, float]] | None = None
    for _ in range(args.runs):
        acc.clear()
        c = time.perf_counter()
        d = dl.decode(packets_in=files, dictionaries=dictionaries, kernels=True)
        total = time.perf_counter() - c
        if best is None or total < best[0]:
            best = (total, dict(acc))
    total, parts = best
    what = "plain" if args.plain else "shipped codes and dictionary"
    print(f"{d.decisions.height} rows, {len(files)} packets ({what}); "
          f"fastest of {args.runs} timed decodes: {total * 1e3:.1f} ms wall")
    for name, v in sorted(parts.items(), key=lambda kv: -kv[1]):
        where = f" (inside {INSIDE[name]})" if name in INSIDE else ""
        print(f"  {name:22s} {v * 1e3:6.1f} ms{where}")
    outer = sum(v for k, v in parts.items() if k not in INSIDE)
    print(f"  {'the rest of decode':22s} {(total - outer) * 1e3:6.1f} ms (its own loops: grouping, sorting, "
          "frame slicing, joins)")
    print(f"load average {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
