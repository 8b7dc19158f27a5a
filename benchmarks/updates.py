"""Cost of the update watcher's polling scan, side by side in one run.

Prints the median time of one ``Intake.scan`` for: an empty exchange directory, one complete
policy update waiting (hashes cached after the first scan), and a flood of 1,000 junk files
(the scan looks at ``max_entries`` and moves at most ``max_moves_per_scan`` per call), and a
flood of 200 junk update directories (a manifest of garbage, a non-zip ``policy.npz``) through
the whole watcher, with the RSS before and after.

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
    junk_ms, junk_scans, rss = _junk_dirs(200)
    print(f"scan, empty exchange dir:           {empty:8.1f} us (median of 200)")
    print(f"scan, one incomplete update waiting: {one:8.1f} us (median of 200)")
    print(f"flood of 1000 files: refused in {scans} scans, {flood_ms:.1f} ms in all "
          f"({flood_ms / scans:.2f} ms per scan, at most {limits.max_moves_per_scan} moves each)")
    print(f"flood of 200 junk update dirs through the watcher: refused in {junk_scans} scans, "
          f"{junk_ms:.1f} ms in all; RSS {rss[0]:.1f} -> {rss[1]:.1f} MiB")


def _rss_mib() -> float:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


def _junk_dirs(n: int) -> tuple[float, int, tuple[float, float]]:
    """``n`` hostile update directories dropped at once, refused by the real watcher."""
    import os

    from flight_bundle.bundle import load_bundle
    from flight_bundle.runtime import Runtime
    from flight_bundle.updates.watcher import UpdateWatcher
    from pipeline.signing import keygen
    from schemas.loader import load_mission
    from schemas.update import UpdateLimits
    from tests.conftest import MISSIONS
    from tests.flight_bundle.updates.kit import build_bundle

    class Null:
        def decision(self, record): ...
        def event(self, record): ...
        def close(self): ...

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        keygen(tmp / "keys")
        limits = UpdateLimits(poll_interval_s=0.0, settle_s=0.0)
        bundle = build_bundle(tmp, load_mission(MISSIONS / "lime.yaml"), tmp / "keys", limits=limits)
        ex = tmp / "ex"
        ex.mkdir()
        watcher = UpdateWatcher(Runtime(load_bundle(bundle), Null()), ex)
        watcher.restore()
        rss0 = _rss_mib()
        for i in range(n):
            d = ex / f"junk{i:04d}"
            d.mkdir()
            (d / "policy.npz").write_bytes(os.urandom(4096))
            (d / "update.json").write_bytes(b'{"kind": "policy", "files": [' * 50)
        t0 = time.perf_counter()
        scans = 0
        while any(p.name.startswith("junk") for p in ex.iterdir()) and scans < 1000:
            watcher.between_cycles()
            scans += 1
        ms = (time.perf_counter() - t0) * 1e3
        return ms, scans, (rss0, _rss_mib())


if __name__ == "__main__":
    main()
