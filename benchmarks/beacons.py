"""Beacon ingest rate: real SatNOGS frames decoded and mapped to a mission's columns.

The frames of ``tests/data/satnogs/`` (CPSat's ten beacon modes, ERMINAZ-2's three packets),
each made distinct by its own reception time and a changed CCSDS sequence byte where the
decoder does not check it, are written as a SatNOGS DB CSV export of ``--frames`` rows and run
through :func:`pipeline.beacons.ingest.ingest` with each test mission. Prints frames per second
for the whole ingest (read, decode, map) and for the decoder alone, and where the frames
went (records, skipped beacon types, duplicates once the sequence byte wraps, refused).

    .venv/bin/python benchmarks/beacons.py [--frames 5000]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from datetime import UTC, datetime, timedelta
from pathlib import Path

from pipeline.beacons.decoder import load_decoder
from pipeline.beacons.ingest import ingest
from pipeline.beacons.write import write
from schemas.loader import load_mission

DATA = Path(__file__).resolve().parents[1] / "tests" / "data" / "satnogs"


def _frames(name: str) -> list[bytes]:
    if name == "cpsat":
        lines = (DATA / "cpsat_frames.hex").read_text().splitlines()
        return [bytes.fromhex(line) for line in lines if line and not line.startswith("#")]
    lines = (DATA / "erminaz2_db_export.csv").read_text().splitlines()
    return [bytes.fromhex(line.split("|")[1]) for line in lines]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=5000)
    args = parser.parse_args()
    start = datetime(2026, 10, 7, tzinfo=UTC)
    print(f"{'satellite':<10} {'frames':>7} {'ingest [frame/s]':>17} {'decoder alone [frame/s]':>24} "
          f"{'records':>8} {'skipped':>8} {'duplicates':>10} {'refused':>8}")
    for name, mission, seq_byte in (("cpsat", "cpsat.yaml", 19), ("erminaz2", "erminaz2.yaml", 2)):
        config = load_mission(DATA / mission)
        base = _frames(name)
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "export.csv"
            with path.open("w") as fh:
                for i in range(args.frames):
                    frame = bytearray(base[i % len(base)])
                    frame[seq_byte] = (i // len(base)) % 256  # CCSDS sequence count: not checked
                    when = start + timedelta(seconds=20 * i)
                    fh.write(f"{when:%Y-%m-%d %H:%M:%S}|{bytes(frame).hex()}\n")
            t0 = time.perf_counter()
            result = ingest(config, path)
            t_ingest = time.perf_counter() - t0
            write(result, Path(tmp) / "out.parquet", "parquet")
        decoder = load_decoder(config.telemetry.sources.satnogs.decoder)
        t0 = time.perf_counter()
        for i in range(args.frames):
            decoder.fields(base[i % len(base)])
        t_decode = time.perf_counter() - t0
        print(f"{name:<10} {args.frames:>7} {args.frames / t_ingest:>17.0f} "
              f"{args.frames / t_decode:>24.0f} {len(result.records):>8} {len(result.skipped):>8} "
              f"{len(result.duplicates):>10} {len(result.refused):>8}")


if __name__ == "__main__":
    main()
