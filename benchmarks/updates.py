"""Cost of the update watcher's polling scan, side by side in one run.

Prints the median time of one ``Intake.scan`` for: an empty exchange directory, one complete
policy update waiting (hashes cached after the first scan), and a flood of 1,000 junk files
(the scan looks at ``max_entries`` and moves at most ``max_moves_per_scan`` per call).

    .venv/bin/python benchmarks/updates.py
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path


def _median_us(fn, n=200) -> float:
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e6)
    return statistics.median(times)


def main() -> None:
    from flight_bundle.updates.intake import Intake
    from schemas.update import UpdateLimits

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        (tmp / "ex").mkdir()
        limits = UpdateLimits()
        intake = Intake(exchange=tmp / "ex", staging=tmp / "staging", limits=limits,
                        mission="lime", bundle_id="0" * 64, key=None, hooks_enabled=False,
                        last_version=lambda kind: 0)
        empty = _median_us(lambda: intake.scan())
        waiting = tmp / "ex" / "half"
        waiting.mkdir()
        (waiting / "policy.npz").write_bytes(b"x" * 100_000)  # no manifest yet: waits
        one = _median_us(lambda: intake.scan(stage=False))
        for i in range(1000):
            (tmp / "ex" / f"junk{i:04d}").write_bytes(b"x")
        t0 = time.perf_counter()
        scans = 0
        while any(p.name.startswith("junk") for p in (tmp / "ex").iterdir()):
            intake.scan()
            scans += 1
        flood_ms = (time.perf_counter() - t0) * 1e3
    print(f"scan, empty exchange dir:           {empty:8.1f} us (median of 200)")
    print(f"scan, one incomplete update waiting: {one:8.1f} us (median of 200)")
    print(f"flood of 1000 files: refused in {scans} scans, {flood_ms:.1f} ms in all "
          f"({flood_ms / scans:.2f} ms per scan, at most {limits.max_moves_per_scan} moves each)")


if __name__ == "__main__":
    main()
