"""Soak: the real serve loop under a mixed stream of good and hostile records, with drop-ins.

    .venv/bin/python benchmarks/soak.py [--minutes 10] [--rate 200] [--hostile 0.1]

Runs ``flight-bundle serve`` on a lime bundle over localhost UDP with the CCSDS sink and an
exchange directory, sends ``--rate`` records per second for ``--minutes`` (a share
``--hostile`` of them hostile: deep nesting, huge integers, non-finite numbers, non-UTF-8 bytes,
over-long datagrams, records without a time), drops a signed policy update every two minutes
and a hostile signed one in between, samples the serve process's resident memory, stops it
with SIGTERM, then decodes the whole outbox. Every figure printed comes from this one run:
records sent, decisions, refusals by reason, dropped datagrams, updates accepted and refused,
RSS over time (growth after the first minute), and rows recovered from the outbox.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

UPDATE_EVERY_S = 120.0
RSS_EVERY_S = 5.0


def hostile_datagrams(good: bytes, t: float) -> list[bytes]:
    """One datagram of each hostile class, built around a good record."""
    record = json.loads(good)
    no_time = {k: v for k, v in record.items() if k != "TIME_S"}
    return [
        b"[" * 5_000 + b"]" * 5_000,                                        # deep nesting
        json.dumps({**record, "EXTRA": 10**400}).encode(),                  # huge integer
        good.replace(b'"EPS_BATT_V": ', b'"EPS_BATT_V": NaN, "X": ', 1),    # non-finite
        good[:40] + b"\xff\xfe" + good[40:],                                # not UTF-8
        good + b" " * 40_000,                                               # over-long
        json.dumps(no_time).encode(),                                       # no time
        json.dumps({**record, "TIME_S": float("inf")}).encode().replace(b"Infinity", b"1e999"),
    ]


def rss_kib(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


def build(tmp: Path, n_records: int):
    import numpy as np

    from pipeline.signing import keygen
    from pipeline.telemetry_writer import rollout_records, units_of
    from schemas.loader import load_mission
    from tests.flight_bundle.updates import kit

    mission = load_mission(ROOT / "missions" / "lime.yaml")
    keygen(tmp / "keys")
    bundle = kit.build_bundle(tmp, mission, tmp / "keys")
    interval = mission.episode.decision_interval
    day = rollout_records(mission, seed=1, duration_s=86_400.0)
    span = day[-1]["TIME_S"] - day[0]["TIME_S"] + interval
    # the day repeated, later in mission time each round: records keep coming in time order
    records = [{**r, "TIME_S": r["TIME_S"] + (i // len(day)) * span}
               for i, r in ((i, day[i % len(day)]) for i in range(n_records))]
    units = units_of(mission)
    from flight_bundle.translator import UNITS_KEY

    lines = [json.dumps({k: float(v) if isinstance(v, np.floating) else v for k, v in r.items()}
                        | {UNITS_KEY: units}).encode() for r in records]
    return mission, bundle, lines


def make_updates(tmp: Path, mission, bundle: Path, count: int) -> list[tuple[str, Path]]:
    """Alternating good and hostile signed policy updates, versions 1, 2, ..."""
    from tests.flight_bundle.updates import kit

    out = []
    for i in range(count):
        version = i + 1
        if i % 2 == 0:
            npz, meta = kit.policy_files(mission, seed=version)
            files, label, check = {"policy.npz": npz, "policy.json": meta}, "good", True
        else:
            _, meta = kit.policy_files(mission, seed=version)
            files = {"policy.npz": kit.hostile_npz("bomb", mission), "policy.json": meta}
            label, check = "hostile", False
        path = tmp / f"upd-{version}"
        kit.make("policy", files, bundle, tmp / "keys", path, version, check=check)
        out.append((label, path))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=200.0, help="records per second")
    ap.add_argument("--hostile", type=float, default=0.1, help="share of hostile records")
    args = ap.parse_args()
    duration_s = args.minutes * 60.0
    n_total = int(duration_s * args.rate)
    n_good = int(n_total * (1.0 - args.hostile))

    with tempfile.TemporaryDirectory() as tmpdir:
        tmp = Path(tmpdir)
        print(f"building the bundle and {n_good} good records ...", flush=True)
        mission, bundle, lines = build(tmp, n_good)
        updates = make_updates(tmp, mission, bundle, max(1, int(duration_s // UPDATE_EVERY_S) * 2))
        exchange, outbox = tmp / "exchange", tmp / "outbox"
        exchange.mkdir()
        proc = subprocess.Popen(
            [sys.executable, "-m", "flight_bundle.onboard_cli", "serve", str(bundle),
             "--telemetry", "udp:0", "--announce", "--exchange", str(exchange),
             "--outbox", str(outbox)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT,
            env={**os.environ, "PYTHONPATH": str(ROOT)},
        )
        port = None
        while port is None:
            line = proc.stderr.readline()
            if not line:
                raise SystemExit(f"serve ended before it was ready: {proc.stdout.read()}")
            if line.startswith("ready udp:"):
                port = int(line.strip().rsplit(":", 1)[1])
        stderr_lines: list[str] = []
        drain = threading.Thread(target=lambda: stderr_lines.extend(proc.stderr), daemon=True)
        drain.start()

        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        rss: list[tuple[float, int]] = []
        sent = hostile_sent = 0
        i_good = 0
        i_update = 0
        start = time.monotonic()
        next_rss = next_update = 0.0
        batch = max(1, int(args.rate / 20))  # 20 batches a second
        every = int(round(1.0 / args.hostile)) if args.hostile > 0 else 0
        hostile_i = 0
        while i_good < len(lines):
            now = time.monotonic() - start
            if now >= next_rss:
                rss.append((now, rss_kib(proc.pid)))
                next_rss += RSS_EVERY_S
            if now >= next_update and i_update < len(updates):
                kit_drop(updates[i_update][1], exchange)
                i_update += 1
                next_update += UPDATE_EVERY_S / 2
            for _ in range(batch):
                if i_good >= len(lines):
                    break
                if every and (sent + 1) % every == 0:
                    pool = hostile_datagrams(lines[i_good], now)
                    sock.sendto(pool[hostile_i % len(pool)], ("127.0.0.1", port))
                    hostile_i += 1
                    hostile_sent += 1
                else:
                    sock.sendto(lines[i_good], ("127.0.0.1", port))
                    i_good += 1
                sent += 1
            target = sent / args.rate
            delay = target - (time.monotonic() - start)
            if delay > 0:
                time.sleep(delay)
        wall = time.monotonic() - start
        time.sleep(1.0)
        rss.append((time.monotonic() - start, rss_kib(proc.pid)))
        proc.send_signal(signal.SIGTERM)
        out, _ = proc.communicate(timeout=60)
        drain.join(timeout=5)
        summary = json.loads(out.strip().splitlines()[-1])

        from pipeline.downlink.decode import decode

        t0 = time.perf_counter()
        decoded = decode([outbox])
        decode_s = time.perf_counter() - t0
        events = decoded.events
        kinds = {}
        if events is not None and events.height:
            for kind in events["kind"].to_list():
                kinds[kind] = kinds.get(kind, 0) + 1

    first_min = [kib for t, kib in rss if t >= 60.0]
    growth = (max(first_min) - first_min[0]) / 1024 if len(first_min) > 1 else float("nan")
    print(f"\nsoak: {args.minutes:g} min at {args.rate:g} records/s ({wall:.0f} s of sending)")
    print(f"  records sent          {sent} ({sent - hostile_sent} good, {hostile_sent} hostile)")
    print(f"  cycles (decided)      {summary['cycles']}: {summary['recommendations']} "
          f"recommendations, {summary['refused']} refused")
    print(f"  refused by reason     {json.dumps(summary['refused_by_reason'], sort_keys=True)}")
    print(f"  dropped datagrams     {summary['dropped']}")
    print(f"  accounted             {summary['cycles'] + summary['dropped']} of {sent} sent")
    print(f"  updates dropped in    {i_update} (good and hostile alternately): "
          f"accepted {kinds.get('update_accepted', 0)}, rejected {kinds.get('update_rejected', 0)}, "
          f"confirmed {kinds.get('update_confirmed', 0)}")
    print(f"  serve RSS             {rss[0][1] / 1024:.1f} MiB at start, "
          f"{max(k for _, k in rss) / 1024:.1f} MiB peak; growth after the first minute "
          f"{growth:.1f} MiB (target < 5)")
    print("  RSS samples (s, MiB)  " + ", ".join(f"{t:.0f}:{k / 1024:.1f}" for t, k in rss[::12]))
    rows = decoded.decisions.height
    print(f"  outbox decoded        {rows} decision rows of {summary['cycles']} cycles "
          f"({100.0 * rows / max(1, summary['cycles']):.2f} %), {len(decoded.damaged)} damaged, "
          f"in {decode_s:.2f} s")


def kit_drop(update: Path, exchange: Path) -> None:
    from tests.flight_bundle.updates import kit

    kit.drop(update, exchange)


if __name__ == "__main__":
    main()
