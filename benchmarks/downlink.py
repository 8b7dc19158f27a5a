"""Downlink figures on a six-month twin rollout of the lime mission, in its telemetry columns.

Telemetry comes from the twin (``pipeline.telemetry_writer.rollout_records``, episodes chained
until six months of 300 s decisions are reached); the onboard translator turns each record into
the observation, and the trained lime agent flies it (``tests/data/lime_agent``, what ``make run``
produces: its action probabilities are the recommendations the bundle would downlink), or with
``--flown-by rule`` the rule the first four sessions measured on (charge when the battery is
low, desaturate when a wheel is high, else drift; probabilities a softmax of its scores). Prints:
bytes per decision record against CSV+gzip of the same records at the same precision, by packet
size and zstd level without prefix codes, then with the prefix codes a bundle ships (trained as
the bundle stage trains them, on a twin rollout of its own); encode cost per record, decode
throughput, and the worst round-trip error in units of the declared step; and leaves the
shipped outbox for a fresh-process ``pipeline downlink decode``.

    .venv/bin/python benchmarks/downlink.py [--days 182.5] [--cache /tmp/lime-rollout.pkl] [--flown-by rule]
"""

from __future__ import annotations

import argparse
import csv
import gzip
import hashlib
import io
import math
import os
import pickle
import tempfile
import time
from pathlib import Path

import numpy as np

#: What flies the rollouts: ``agent``, the trained lime agent that ``make run`` produces
#: (``tests/data/lime_agent``; its probabilities are the recommendations a bundle would make),
#: or ``rule``, the softmax rule the first four sessions' figures were measured on.
FLOWN_BY = ("agent", "rule")
AGENT = Path(__file__).resolve().parents[1] / "tests" / "data" / "lime_agent"


def flyer(mission, flown_by: str):
    """An object with ``act(obs) -> int`` and ``probs(obs) -> array`` (see :data:`FLOWN_BY`)."""
    if flown_by == "agent":
        from pipeline.training.trained import load_trained

        trained = load_trained(AGENT)

        class Agent:
            def probs(self, obs):
                return np.asarray(trained.probs(np.asarray(obs)), dtype=np.float64).ravel()

            def act(self, obs):
                return int(np.argmax(self.probs(obs)))

        return Agent()
    if flown_by != "rule":
        raise ValueError(f"flown_by: expected one of {FLOWN_BY}, got {flown_by!r}")
    spec = mission.observation_spec
    batt = spec.index("battery_charge_fraction")
    wheels = spec.feature_slice("wheel_speed_fraction")

    class Rule:
        def scores(self, obs):
            low = 0.4 - float(obs[batt])
            high = float(np.max(np.abs(obs[wheels]))) - 0.6
            return np.array([0.1, 8 * low, 8 * high])

        def probs(self, obs):
            s = self.scores(obs)
            p = np.exp(s - s.max())
            return p / p.sum()

        def act(self, obs):
            return int(np.argmax(self.scores(obs)))

    return Rule()


def decision_record(row: dict, cycle: int, translator, policy, mission) -> dict:
    """The decision record the onboard runtime writes for telemetry ``row`` flown by ``policy``
    (a refused row: no recommendation, its problems say why)."""
    from schemas.errors import TelemetryError

    names = mission.action_spec.names
    try:
        obs = np.asarray(translator.translate(row).observation)
    except TelemetryError as exc:
        return {"time_s": row["TIME_S"], "cycle": cycle, "action": None, "action_index": None, "probs": {},
                "authority": None, "approval": "none", "observation": {}, "telemetry": row,
                "problems": [str(exc)]}
    p = policy.probs(obs)
    i = int(np.argmax(p))
    return {"time_s": row["TIME_S"], "cycle": cycle, "action": names[i], "action_index": i,
            "probs": dict(zip(names, p.tolist(), strict=True)), "authority": "recommend", "approval": "pending",
            "observation": dict(zip(mission.observation_spec.names, obs.tolist(), strict=True)),
            "telemetry": row, "problems": []}


def rollout(mission, days: float, seed0: int = 0, flown_by: str = "agent") -> list[dict]:
    """Decision records of ``days`` of chained twin episodes (seeds from ``seed0``) flown by
    ``flown_by`` (:data:`FLOWN_BY`), as the onboard runtime would record them."""
    from flight_bundle.translator import Translator
    from pipeline.telemetry_writer import rollout_records

    rule, translator = flyer(mission, flown_by), Translator(mission.translator_config, mission.observation_spec)
    want = int(days * 86400 / mission.episode.decision_interval)
    records, t_off, seed = [], 0.0, seed0
    while len(records) < want:
        tel = rollout_records(mission, seed=seed, duration_s=days * 86400.0, policy=rule)
        for row in tel:
            row = dict(row, TIME_S=row["TIME_S"] + t_off)
            records.append(decision_record(row, len(records), translator, rule, mission))
        t_off = records[-1]["time_s"] + mission.episode.decision_interval
        seed += 1
    return records[:want]


def cached_rollout(mission, days: float, cache: Path | None, flown_by: str = "agent") -> list[dict]:
    """The rollout of ``days``, from ``cache`` when it was made for this very mission file (and
    flown by the same :data:`FLOWN_BY`).

    The cache holds the mission's hash beside the records: records made before the mission
    changed (an observation scale, a column) would mix old observations with new telemetry, so a
    cache for another mission or length is rolled out again and overwritten. Twin code changes
    are not in the key: delete the cache after one.
    """
    key = hashlib.sha256(f"{mission.model_dump_json()}|{days}|{flown_by}".encode()).hexdigest()
    if cache is not None and cache.exists():
        held = pickle.loads(cache.read_bytes())
        if isinstance(held, dict) and held.get("key") == key:
            return held["records"]
        print(f"{cache} was made for another mission file, length or flyer: rolling out again")
    records = rollout(mission, days, flown_by=flown_by)
    if cache is not None:
        cache.write_bytes(pickle.dumps({"key": key, "records": records}))
    return records


def lime_inputs(ap: argparse.ArgumentParser | None = None):
    """``--cache`` and ``--days`` added to ``ap`` (its own options too) and parsed; returns
    ``(args, mission, records, config)``: lime, its rollout (:func:`cached_rollout`) and its
    packet settings, what every downlink benchmark starts from."""
    from pipeline.downlink.decode import packet_config_for
    from schemas.loader import load_mission

    ap = ap or argparse.ArgumentParser()
    ap.add_argument("--cache", type=Path, default=None, help="pickle of the rollout records")
    ap.add_argument("--days", type=float, default=182.5)
    ap.add_argument("--flown-by", choices=FLOWN_BY, default="agent", help="what flies the rollouts")
    args = ap.parse_args()
    mission = load_mission(Path(__file__).parents[1] / "missions" / "lime.yaml")
    records = cached_rollout(mission, args.days, args.cache, args.flown_by)
    return args, mission, records, packet_config_for(mission)

def layout_of(mission, config, codes=None):
    """The packet layout ``mission``'s encoder writes under ``config`` (and its decoder reads)."""
    from schemas.packet import build_layout

    return build_layout(config, mission.observation_spec, mission.action_spec,
                        mission.translator_config, mission.name, codes)


def csv_gzip_bytes(layout, records) -> int:
    """CSV of every field, each value printed to its declared step, then gzip -9."""
    fields = [f for s in layout.streams for f in s.fields
              if (f.name != "cycle" or s.tier == 0) and f.key != "basis"]
    buf = io.StringIO()
    w = csv.writer(buf)
    w.writerow([f.name for f in fields] + ["problems"])
    for r in records:
        row = []
        for f in fields:
            where, _, sub = f.key.partition("/")
            v = r[where].get(sub) if sub else r[where if f.key != "action_index" else "action"]
            if f.kind == "float" and v is not None:
                dec = max(0, -math.floor(math.log10(f.step)))
                v = f"{round(v / f.step) * f.step:.{dec}f}"
            row.append(v)
        w.writerow(row + [";".join(r["problems"])])
    return len(gzip.compress(buf.getvalue().encode(), 9))


def encode(config, layout, records, out: Path, collect=False):
    from flight_bundle.downlink import Encoder

    enc = Encoder(config, out, layout, fsync=False)
    if collect:
        enc.collect_inputs = []
    t, c = time.perf_counter(), time.process_time()
    for r in records:
        enc.add_decision(r)
    enc.close()
    dt = time.perf_counter() - t
    enc.cpu_s = time.process_time() - c  # CPU time: the machine is shared, wall time is not ours
    files = sorted(out.glob("*.pkt"))
    return enc, dt, [(f.name, f.read_bytes()) for f in files]


def train_shipped(mission, config, flown_by: str, days: float | None = None, threshold_bits: float | None = None):
    """The prefix codes a bundle ships, trained as the bundle stage trains them
    (``pipeline.downlink.training.train_codes``) on a twin rollout of ``days`` (default: the
    bundle's) with other seeds than the benchmarks' records, and how many bodies they saw."""
    from pipeline.downlink.training import CODE_THRESHOLD_BITS, TRAIN_DAYS, train_codes

    layout = layout_of(mission, config)
    training = rollout(mission, TRAIN_DAYS if days is None else days, seed0=1000, flown_by=flown_by)
    trainer, _, _ = encode(config, layout, training, Path(tempfile.mkdtemp(prefix="downlink-train-")), collect=True)
    codes = train_codes(layout, trainer.collect_inputs,
                        CODE_THRESHOLD_BITS if threshold_bits is None else threshold_bits)
    return codes, len(trainer.collect_inputs)


def csv_gzip_per_window(layout, records, window_s: float) -> int:
    """The same CSV, gzip -9 per pass window (header included in each): per-packet framing."""
    total, start = 0, 0
    while start < len(records):
        w0 = math.floor(records[start]["time_s"] / window_s)
        end = start
        while end < len(records) and math.floor(records[end]["time_s"] / window_s) == w0:
            end += 1
        total += csv_gzip_bytes(layout, records[start:end])
        start = end
    return total


def print_by_apid(files, n: int) -> None:
    """Bytes per record of each APID (stream) over ``(name, bytes)`` packet files."""
    per_apid: dict[int, int] = {}
    for name, b in files:
        apid = int(name.split("_")[1], 16)
        per_apid[apid] = per_apid.get(apid, 0) + len(b)
    print("  by APID: " + ", ".join(f"0x{a:03x} {v / n:.1f} B/record" for a, v in sorted(per_apid.items())))


def timed_decode(files, label: str):
    """Decode ``files`` five times; prints the best wall and CPU throughput, returns the result."""
    import resource

    from pipeline.downlink.decode import decode

    decode(packets_in=files[:50])  # warm: imports
    best = cpu = math.inf
    for _ in range(5):
        t, c = time.perf_counter(), time.process_time()
        r0 = resource.getrusage(resource.RUSAGE_SELF)
        d = decode(packets_in=files)
        r1 = resource.getrusage(resource.RUSAGE_SELF)
        best = min(best, time.perf_counter() - t)
        if time.process_time() - c < cpu:
            cpu = time.process_time() - c
            sys_s, faults = r1.ru_stime - r0.ru_stime, r1.ru_minflt - r0.ru_minflt
    print(f"{label} (load average {os.getloadavg()[0]:.1f}): "
          f"{d.decisions.height / best / 1e6:.2f} M records/s wall, "
          f"{d.decisions.height / cpu / 1e6:.2f} M records/s CPU ({d.decisions.height} rows, "
          f"{len(files)} packets in {best * 1e3:.0f} ms wall, {cpu * 1e3:.0f} ms CPU, best of 5; "
          f"of that CPU {sys_s * 1e3:.0f} ms in the kernel, {faults} page faults)")
    return d


def round_trip_worst(layout, records, decoded) -> float:
    from pipeline.downlink.frames import column_name

    df = decoded.decisions.sort("cycle")
    worst = 0.0
    for stream in layout.streams:
        for f in stream.fields:
            if f.kind != "float":
                continue
            where, _, sub = f.key.partition("/")
            want = np.array([r[where].get(sub) if sub else r[where] for r in records], float)
            got = df[column_name(f)].to_numpy().astype(float)
            if not np.array_equal(np.isnan(want), np.isnan(got)):
                raise SystemExit(f"round trip: {f.name}: missing values differ")
            ok = ~np.isnan(want)
            worst = max(worst, float(np.max(np.abs(got[ok] - want[ok]), initial=0) / f.step))
    return worst


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--days", type=float, default=182.5)
    ap.add_argument("--cache", type=Path, default=None,
                    help="pickle of the rollout records (written if missing, read if present)")
    ap.add_argument("--flown-by", choices=FLOWN_BY, default="agent", help="what flies the rollouts")
    ap.add_argument("--code-threshold", type=float, default=None,
                    help="[bit/value] columns costlier than this get prefix codes (default: the bundle's)")
    ap.add_argument("--train-days", type=float, default=None,
                    help="[d] twin time the shipped codes are trained on (default: the bundle's)")
    args = ap.parse_args()

    from pipeline.downlink.decode import packet_config_for
    from pipeline.downlink.training import TRAIN_DAYS
    from schemas.loader import load_mission

    mission = load_mission(Path(__file__).parents[1] / "missions" / "lime.yaml")
    t = time.perf_counter()
    records = cached_rollout(mission, args.days, args.cache, args.flown_by)
    acts = [r["action"] for r in records if r["action"]]
    print(f"rollout: {len(records)} decision records over {args.days} days flown by the {args.flown_by} "
          f"({time.perf_counter() - t:.0f} s; actions "
          + ", ".join(f"{a} {acts.count(a) / len(acts):.0%}" for a in mission.action_spec.names) + ")")
    config = packet_config_for(mission)
    layout = layout_of(mission, config)
    n = len(records)
    tmp = Path(tempfile.mkdtemp(prefix="downlink-bench-"))
    print(f"declared precisions: time {config.time_step_s:g} s, probabilities "
          f"{config.probability_step:g}, observation {config.observation_step:g}, telemetry "
          + ", ".join(f"{f.name.removeprefix('tlm.')} {f.step:g} {f.unit}"
                      for s in layout.streams for f in s.fields if f.name.startswith("tlm.")))
    csvgz = csv_gzip_bytes(layout, records)
    csvgz_w = csv_gzip_per_window(layout, records, config.pass_interval_s)
    print(f"CSV+gzip -9, same records, same precision: {csvgz / n:.1f} B/record as one file, "
          f"{csvgz_w / n:.1f} B/record gzipped per {config.pass_interval_s / 3600:g} h window")
    print(f"packet size and zstd level ({config.pass_interval_s / 3600:g} h windows, no prefix codes, "
          "meta packets included):")
    for size, level in ((1024, 3), (4096, 3), (16384, 3), (config.max_packet_bytes, 12),
                        (config.max_packet_bytes, 19)):
        cfg = config.model_copy(update={"max_packet_bytes": size, "zstd_level": level})
        e_, _, fs = encode(cfg, layout, records, tmp / f"size{size}-{level}")
        tot = sum(len(b) for _, b in fs)
        print(f"  max {size:5d} B, level {level:2d}: {len(fs):5d} packets, {tot / n:6.1f} B/record "
              f"({csvgz / tot:.1f}x smaller than one-file CSV+gzip, {csvgz_w / tot:.1f}x than "
              f"per-window), encode {e_.cpu_s / n * 1e6:.1f} us/record CPU")
    enc, dt, files = encode(config, layout, records, tmp / "full")
    total = sum(len(b) for _, b in files)
    print(f"no prefix codes ({config.max_packet_bytes} B, level {config.zstd_level}): {len(files)} packets, "
          f"max {max(len(b) for _, b in files)} B, {total / n:.1f} B/record, "
          f"{csvgz / total:.1f}x smaller than CSV+gzip (one file), {csvgz_w / total:.1f}x (per window)")
    print_by_apid(files, n)
    print(f"encode cost: {dt / n * 1e6:.1f} us/record wall, {enc.cpu_s / n * 1e6:.1f} us/record "
          "CPU (outbox writes included, no fsync)")
    d = timed_decode(files, "decode, no prefix codes")
    worst = round_trip_worst(layout, records, d)
    print(f"round trip: worst |decoded - sent| = {worst:.4f} step (bound 0.5), "
          f"damaged {len(d.damaged)}, gaps {len(d.gaps)}")
    # what ships: prefix codes trained as the bundle stage trains them (pipeline.downlink.training),
    # on a twin rollout of its own (other seeds), then the six months encoded with them
    train_days = TRAIN_DAYS if args.train_days is None else args.train_days
    t = time.perf_counter()
    codes, bodies = train_shipped(mission, config, args.flown_by, train_days, args.code_threshold)
    trained_s = time.perf_counter() - t
    ship_layout = layout_of(mission, config, codes)
    enc_s, dt_s, files_s = encode(config, ship_layout, records, tmp / "shipped")
    total_s = sum(len(b) for _, b in files_s)
    print(f"shipped (prefix codes for {len(codes)} columns trained on {bodies} bodies of a {train_days:g} d "
          f"twin rollout with other seeds in {trained_s:.1f} s): {len(files_s)} packets, {total_s / n:.2f} "
          f"B/record ({csvgz / total_s:.2f}x smaller than one-file CSV+gzip, {csvgz_w / total_s:.2f}x "
          f"than per-window); encode {dt_s / n * 1e6:.1f} us/record wall, {enc_s.cpu_s / n * 1e6:.1f} "
          "us/record CPU")
    print_by_apid(files_s, n)
    ds = timed_decode(files_s, "decode, shipped")
    worst = round_trip_worst(ship_layout, records, ds)
    print(f"round trip (shipped): worst |decoded - sent| = {worst:.4f} step (bound 0.5), "
          f"damaged {len(ds.damaged)}, gaps {len(ds.gaps)}")
    out = tmp / "shipped-outbox"
    out.mkdir()
    for name, data in files_s:
        (out / name).write_bytes(data)
    print(f"shipped outbox for a fresh-process decode: {out} "
          f"(/usr/bin/time pipeline downlink decode {out} --out d.parquet)")
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")


if __name__ == "__main__":
    main()
