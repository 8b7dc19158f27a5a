"""Side by side: downlink encode and decode of this tree against another tree, alternately.

The machine is shared, so absolute timings drift with its load; running both trees in turn on
the same inputs gives a ratio that does not. The other tree is a checkout of an earlier commit
(``git archive COMMIT | tar -x -C DIR``). Inputs: the rollout records of ``benchmarks/downlink.py``
(``--cache``); each tree decodes the packets its own encoder writes for them without a
dictionary (so trees of different wire schemas compare too), or with ``--shipped`` with the
prefix codes and dictionary a bundle would ship (trained once, by this tree, as the bundle
stage trains them, and handed to both: both trees must read layouts with codes). Prints, per
tree and round, the best of ``--decodes`` decode CPU (all threads) and wall times of all
records, the encode CPU time per record of the first ``--encode`` records and the bytes.

    .venv/bin/python benchmarks/downlink_ab.py --other /tmp/before --cache /tmp/dl182.pkl [--shipped]
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]

RUN = r'''
import inspect, json, pickle, sys, tempfile, time
from pathlib import Path
from flight_bundle.downlink import Encoder
from pipeline.downlink.decode import decode, packet_config_for
from schemas.loader import load_mission
from schemas.packet import build_layout
every = pickle.loads(Path(sys.argv[2]).read_bytes())
records = every[: int(sys.argv[3])]
mission = load_mission(Path("missions/lime.yaml"))
tables = pickle.loads(Path(sys.argv[5]).read_bytes()) if len(sys.argv) > 5 else None
config = packet_config_for(mission).model_copy(update={"use_dictionary": tables is not None})
zdict = tables["zdict"] if tables else None
extra = (tables["dictionary_id"], tables["codes"]) if tables else ()
layout = build_layout(config, mission.observation_spec, mission.action_spec,
                      mission.translator_config, mission.name, *extra)
dicts = {"dictionaries": [zdict]} if zdict else {}
out = Path(tempfile.mkdtemp())
enc = Encoder(config, out, layout, dictionary=zdict, fsync=False)
for r in every:
    enc.add_decision(r)
enc.close()
files = [(f.name, f.read_bytes()) for f in sorted(out.glob("*.pkt"))]
fast = {"kernels": True} if "kernels" in inspect.signature(decode).parameters else {}  # compiled
decode(packets_in=files[:50], **fast, **dicts)  # warm: imports, numba's cache
best = wall = 1e9
for _ in range(int(sys.argv[4])):
    c, w = time.process_time(), time.perf_counter()
    d = decode(packets_in=files, **fast, **dicts)
    best, wall = min(best, time.process_time() - c), min(wall, time.perf_counter() - w)
assert not d.damaged, d.damaged[:3]
enc = Encoder(config, Path(tempfile.mkdtemp()), layout, dictionary=zdict, fsync=False)
c = time.process_time()
for r in records:
    enc.add_decision(r)
enc.close()
print(json.dumps({"rows": d.decisions.height, "decode_ms": best * 1e3, "decode_wall_ms": wall * 1e3,
                  "encode_us": (time.process_time() - c) / len(records) * 1e6,
                  "bytes": sum(len(b) for _, b in files)}))
'''


def shipped_tables(mission, flown_by: str) -> dict:
    """The prefix codes and dictionary a bundle would ship (``pipeline.downlink.tables``)."""
    from downlink import train_shipped

    from flight_bundle.downlink import dictionary_id
    from pipeline.downlink.decode import packet_config_for

    plain = packet_config_for(mission).model_copy(update={"use_dictionary": False})
    zdict, codes, _ = train_shipped(mission, plain, flown_by)
    return {"zdict": zdict, "codes": codes, "dictionary_id": dictionary_id(zdict)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--other", type=Path, required=True, help="the other tree (a checkout)")
    ap.add_argument("--cache", type=Path, required=True, help="rollout records (benchmarks/downlink.py)")
    ap.add_argument("--days", type=float, default=182.5)
    ap.add_argument("--flown-by", choices=("agent", "rule"), default="agent", help="what flies the rollout")
    ap.add_argument("--encode", type=int, default=20000, help="records to time the encoder on")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--decodes", type=int, default=3, help="decodes per round; the best is kept")
    ap.add_argument("--shipped", action="store_true", help="with the prefix codes and dictionary a bundle ships")
    args = ap.parse_args()
    sys.path.insert(0, str(HERE / "benchmarks"))
    from downlink import cached_rollout

    from schemas.loader import load_mission

    mission = load_mission(HERE / "missions" / "lime.yaml")
    records = cached_rollout(mission, args.days, args.cache, args.flown_by)
    tmp = Path(tempfile.mkdtemp(prefix="downlink-ab-"))
    (tmp / "records.pkl").write_bytes(pickle.dumps(records))
    shipped = []
    if args.shipped:
        shipped = [str(tmp / "tables.pkl")]
        (tmp / "tables.pkl").write_bytes(pickle.dumps(shipped_tables(mission, args.flown_by)))
    trees = {"other": args.other.resolve(), "this": HERE}
    results: dict[str, list[dict]] = {k: [] for k in trees}
    for _ in range(args.rounds):
        for name, tree in trees.items():
            out = subprocess.run(
                [sys.executable, "-c", RUN, "-", str(tmp / "records.pkl"),
                 str(args.encode), str(args.decodes), *shipped],
                cwd=tree, capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(tree)},
            )
            if out.returncode:
                raise SystemExit(f"{name} ({tree}): {out.stderr[-2000:]}")
            results[name].append(json.loads(out.stdout.strip().splitlines()[-1]))
    for name, rs in results.items():
        cpu = [round(r["decode_ms"]) for r in rs]
        wall = [round(r.get("decode_wall_ms", 0)) for r in rs]  # 0: a tree whose script had no wall time
        size = f", {rs[0]['bytes'] / rs[0]['rows']:.2f} B/record" if "bytes" in rs[0] else ""
        print(f"{name:5s} {trees[name]}: {rs[0]['rows']} rows{size}; decode ms (best of {args.decodes}, per round) "
              f"CPU {cpu} wall {wall}; encode us/record {[round(r['encode_us'], 1) for r in rs]}")
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")


if __name__ == "__main__":
    main()
