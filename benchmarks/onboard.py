"""Onboard runtime figures: cycle time, inference time, serving memory, installed size.

    .venv/bin/python benchmarks/onboard.py [--records 2000] [--mission lime] [--algorithm ppo]
        [--source udp] [--phases] [--compare OTHER_TREE --runs 3]

1. Builds a lime bundle (an SB3 64-64 tanh MLP exported to arrays) and a telemetry file from a
   seeded twin rollout (``--mission twou``: the 2U, whose telemetry runs every conversion).
2. Replays the file through ``flight-bundle serve`` in its own process, which reports the
   median cycle time (translate + infer + encode/write) and its peak resident memory (VmHWM).
3. Times one forward pass side by side in this process: numpy bundle policy, torch actor, SB3
   ``predict``.
   With ``--algorithm`` other than ppo the bundle is that algorithm's (a seeded, untrained
   network of its kind, or the mission's rule), and step 3 times the numpy policy alone (for
   ``recurrent_ppo`` one decision: one LSTM step with the state carried).
4. Sums the installed size of the flight runtime's dependency closure (``pip install .``)
   against the training environment's (``.[ground]``).

``--source udp`` serves the same records as datagrams on localhost (``udp:0``) at ``--rate``
records per second instead of replaying the file. ``--phases`` times each part of the cycle in
this process (units header, translate, policy, recommend, sink; a timer around each call, no
profiler) on the same records. ``--compare TREE`` serves the same bundle and telemetry with
another checkout's code (e.g. ``git -C MAIN archive HEAD | tar -x -C /tmp/base``), alternating
with this tree ``--runs`` times each, and prints each run's median cycle and the median of
each side: on a shared machine only such alternating runs compare two trees fairly.
``--hash`` (with ``--compare``) replays the telemetry, as it is and with one record in four
made hostile, through each tree's runtime and encoder with a fixed clock, and prints the hash
of the decision and event stream and of the outbox bytes: equal hashes, same behaviour.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from importlib import metadata
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def algorithm_bundle(tmp: Path, mission, algo: str):
    """A bundle of ``algo``: a seeded, untrained network of its kind, or the mission's rule."""
    from stable_baselines3.common.vec_env import DummyVecEnv

    from pipeline.training.algorithms import algorithm
    from pipeline.training.checkpoints import policy_meta
    from pipeline.training.export import bundle_files, export_policy, make_manifest, write_bundle
    from pipeline.training.rule import rule_meta
    from pipeline.training.trained import TrainedPolicy
    from schemas.bundle import DownlinkConfig, ValidationSummary
    from tests.flight_bundle.conftest import Built
    from twin.env import CubeSatEnv

    mission = mission.model_copy(
        update={"train": mission.train.model_copy(update={"algorithm": algo})})
    spec = mission.observation_spec
    if algo == "rule_based":
        model, meta = None, rule_meta(mission)
    else:
        vec = DummyVecEnv([lambda: CubeSatEnv(mission, 86400.0)])
        model, meta = algorithm(algo).new(mission.train, vec, 0, None), policy_meta(mission, 0, 0)
    trained = TrainedPolicy(model=model, obs_spec=spec, action_names=mission.action_spec.names,
                            meta=meta, path=tmp / "policy.zip")
    pmeta, arrays = export_policy(trained, spec, trained.action_names)
    files = bundle_files(pmeta, arrays, spec, mission.action_spec, mission.translator_config,
                         DownlinkConfig(health_every_cycles=5))
    manifest = make_manifest(mission.name, files, ValidationSummary(passed=True), spec.size,
                             pmeta.action_names)
    directory, archive = tmp / "bundle", tmp / "b.tar.zst"
    write_bundle(files, manifest, directory, archive)
    return Built(directory, archive, None, mission)


def build(tmp: Path, n_records: int, name: str = "lime", algo: str = "ppo"):
    import torch

    from pipeline.telemetry_writer import rollout_records, write_telemetry
    from schemas.loader import load_mission
    from tests.flight_bundle.conftest import build_bundle

    torch.set_num_threads(1)
    mission = load_mission(ROOT / "missions" / f"{name}.yaml")
    built = (build_bundle(tmp, mission, seed=0) if algo == "ppo"
             else algorithm_bundle(tmp, mission, algo))
    interval = mission.episode.decision_interval
    records = rollout_records(mission, seed=1, duration_s=interval * (n_records - 1))
    path = write_telemetry(tmp / "telemetry.jsonl", mission, records[:n_records])
    return mission, built, path, len(records[:n_records])


def serve_figures(bundle: Path, telemetry: Path, outbox: Path, tree: Path = ROOT,
                  source: str = "file", rate: float = 200.0) -> dict:
    """Run ``flight-bundle serve`` with ``tree``'s code; its last health line and wall time."""
    cmd = [sys.executable, "-m", "flight_bundle.onboard_cli", "serve", str(bundle), "--outbox",
           str(outbox), "--outbox-format", "ccsds"]
    env = {**os.environ, "PYTHONPATH": str(tree)}
    start = time.perf_counter()
    if source == "file":
        proc = subprocess.run(cmd + ["--telemetry", str(telemetry)], capture_output=True,
                              text=True, cwd=tree, env=env, timeout=600)
        stderr, code = proc.stderr, proc.returncode
    else:
        stderr, code = _serve_udp(cmd, env, tree, telemetry, rate)
    wall = time.perf_counter() - start
    if code != 0:
        raise SystemExit(f"serve failed ({tree}): {stderr[-2000:]}")
    healths = [json.loads(line.split(" ", 1)[1]) for line in stderr.splitlines()
               if line.startswith("health ")]
    return {"final": healths[-1], "wall_s": wall}


def _serve_udp(cmd: list[str], env: dict, tree: Path, telemetry: Path, rate: float) -> tuple[str, int]:
    """Serve over ``udp:0``; send each line of ``telemetry`` as a datagram at ``rate`` per second,
    wait until every one is decided (or dropped), stop with SIGTERM."""
    proc = subprocess.Popen(cmd + ["--telemetry", "udp:0", "--announce"], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=tree, env=env)
    lines: list[str] = []
    port = None
    while port is None:
        line = proc.stderr.readline()
        if not line:
            proc.wait(timeout=60)
            return "".join(lines), proc.returncode or 1
        lines.append(line)
        if line.startswith("ready udp:"):
            port = int(line.strip().rsplit(":", 1)[1])
    drain = threading.Thread(target=lambda: lines.extend(proc.stderr), daemon=True)
    drain.start()
    datagrams = [line.encode() for line in telemetry.read_text().splitlines() if line.strip()]
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        start = time.monotonic()
        for i, data in enumerate(datagrams):
            sock.sendto(data, ("127.0.0.1", port))
            delay = (i + 1) / rate - (time.monotonic() - start)
            if delay > 0:
                time.sleep(delay)
    time.sleep(1.0)  # the last datagrams' cycles
    proc.send_signal(signal.SIGTERM)
    proc.communicate(timeout=120)
    drain.join(timeout=10)
    return "".join(lines), proc.returncode


def compare(bundle: Path, telemetry: Path, tmp: Path, other: Path, runs: int, source: str,
            rate: float) -> dict[str, list[float]]:
    """Median cycle [us] of each run, this tree and ``other`` alternating."""
    out: dict[str, list[float]] = {"this": [], "other": []}
    for i in range(runs):
        for label, tree in (("other", other), ("this", ROOT)):
            fig = serve_figures(bundle, telemetry, tmp / f"outbox-{label}-{i}", tree, source, rate)
            out[label].append(fig["final"]["median_cycle_us"])
            print(f"  run {i + 1} {label:5s} ({tree}): median cycle "
                  f"{out[label][-1]:.0f} us over {fig['final']['cycles']} cycles", flush=True)
    return out


#: Run with a tree on PYTHONPATH: replays a file through Runtime + Encoder with fixed clocks
#: (wall time, cycle timer, memory) and prints the hashes of the records and the outbox.
_REPLAY = """
import hashlib, itertools, json, sys, types
from pathlib import Path
import flight_bundle.runtime as rtm
from flight_bundle.bundle import load_bundle
from flight_bundle.serve import Server, parse_source
from flight_bundle.sink import open_sink
bundle_path, telemetry, out = sys.argv[1:4]
ticks = itertools.count()
rtm.time = types.SimpleNamespace(perf_counter=lambda: next(ticks) * 1e-4,
                                 monotonic=lambda: 1000.0, time=lambda: 1.7e9)
rtm.max_rss_kib = lambda: 0
bundle = load_bundle(Path(bundle_path))
sink = open_sink(Path(out), bundle, "ccsds")
stream = hashlib.sha256()
class Tap:
    def decision(self, r):
        stream.update(json.dumps(r, sort_keys=True, default=repr).encode()); sink.decision(r)
    def event(self, r):
        stream.update(json.dumps(r, sort_keys=True, default=repr).encode()); sink.event(r)
    def close(self):
        sink.close()
runtime = rtm.Runtime(bundle, Tap(), clock=lambda: 1.7e9)
Server(runtime, parse_source(telemetry)).run()
h = hashlib.sha256()
for p in sorted(Path(out).rglob("*")):
    if p.is_file():
        h.update(str(p.relative_to(out)).encode()); h.update(p.read_bytes())
print(stream.hexdigest()[:16], h.hexdigest()[:16], runtime.stats.cycles,
      json.dumps(runtime.stats.refused_by_reason, sort_keys=True))
"""


def hostile_copy(telemetry: Path, out: Path) -> Path:
    """The telemetry with one record in four made hostile (a column dropped, a text, a
    wrong unit, the time column dropped, an out-of-range value, no units header)."""
    import random

    rnd = random.Random(1)
    lines = []
    for i, line in enumerate(telemetry.read_text().splitlines()):
        r = json.loads(line)
        cols = [k for k in r if k != "units"]
        if i % 7 == 3:
            del r[rnd.choice(cols)]
        elif i % 11 == 5:
            r[rnd.choice(cols)] = "abc"
        elif i % 13 == 2 and "units" in r:
            r["units"][rnd.choice(list(r["units"]))] = "furlong"
        elif i % 17 == 0:
            del r[cols[0]]
        elif i % 19 == 4:
            r[rnd.choice(cols)] = 1e30
        elif i % 23 == 6:
            r.pop("units", None)
        lines.append(json.dumps(r))
    out.write_text("\n".join(lines) + "\n")
    return out


def replay_hashes(bundle: Path, telemetry: Path, tmp: Path, tree: Path) -> str:
    """``stream-hash outbox-hash cycles refusals`` of ``tree``'s code on ``telemetry``."""
    out = tmp / f"hash-{abs(hash((str(tree), str(telemetry))))}"
    proc = subprocess.run([sys.executable, "-c", _REPLAY, str(bundle), str(telemetry), str(out)],
                          capture_output=True, text=True, cwd=tree, timeout=600,
                          env={**os.environ, "PYTHONPATH": str(tree)})
    if proc.returncode != 0:
        raise SystemExit(f"replay failed ({tree}): {proc.stderr[-2000:]}")
    return proc.stdout.strip()


def phase_times(bundle: Path, telemetry: Path, outbox: Path) -> dict[str, float]:
    """Median [us] of each part of the cycle, timed around each call on the same records."""
    from flight_bundle.bundle import load_bundle
    from flight_bundle.downlink import sink_for_bundle
    from flight_bundle.records import file_records
    from flight_bundle.runtime import Runtime

    loaded = load_bundle(bundle)
    records = list(file_records(telemetry))
    sink = sink_for_bundle(loaded, outbox)
    runtime = Runtime(loaded, sink)
    parts = runtime.parts
    book, translator = runtime._units(parts), parts.translator
    recommender = runtime._recommender
    clock = time.perf_counter
    times: dict[str, list[float]] = {k: [] for k in ("units", "translate", "policy", "recommend",
                                                      "sink", "sum")}
    for cycle, record in enumerate(records):
        t0 = clock()
        record = book.apply(record)
        t1 = clock()
        translation = translator.translate(record)
        t2 = clock()
        recommender.policy.probs(translation.observation)
        t3 = clock()
        rec = recommender.recommend(cycle, translation.time_s, translation)
        t4 = clock()
        sink.decision(rec.decision)
        t5 = clock()
        for key, dt in zip(times, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4,
                                   t5 - t0 - (t3 - t2)), strict=True):
            times[key].append(dt * 1e6)
    sink.close()
    return {k: statistics.median(v[-1000:]) for k, v in times.items()}


def time_forward(mission, built, n: int = 2000) -> dict[str, float]:
    import torch

    from flight_bundle import load_bundle

    policy = load_bundle(built.directory).policy
    obs = np.random.default_rng(0).uniform(-1, 1, (n, mission.observation_spec.size))
    obs32 = obs.astype(np.float32)

    def median_us(fn) -> float:
        times = []
        for i in range(n):
            t0 = time.perf_counter()
            fn(i)
            times.append(time.perf_counter() - t0)
        return float(np.median(times) * 1e6)

    model = built.model
    if policy.recurrent is not None:  # one decision is one step, the state carried
        state = [policy.zero_state()]

        def step(i):
            _, state[0] = policy.step(obs[i], state[0])

        return {"numpy": median_us(step)}
    if model is None:  # another algorithm's bundle: the numpy policy alone
        return {"numpy": median_us(lambda i: policy.probs(obs[i]))}

    def torch_forward(i):
        with torch.no_grad():
            return model.get_distribution(torch.as_tensor(obs32[i : i + 1])).distribution.probs

    def sb3_predict(i):
        model.predict(obs32[i], deterministic=True)

    return {
        "numpy": median_us(lambda i: policy.probs(obs[i])),
        "torch": median_us(torch_forward),
        "sb3_predict": median_us(sb3_predict),
    }


def _dist_size(dist: metadata.Distribution) -> int:
    total = 0
    for f in dist.files or ():
        p = Path(dist.locate_file(f))
        if p.is_file():
            total += p.stat().st_size
    return total


def _closure(roots: list[str]) -> set[str]:
    seen: set[str] = set()
    todo = list(roots)
    while todo:
        name = re.split(r"[\s<>=!~;\[]", todo.pop().strip(), maxsplit=1)[0].lower()
        name = name.replace("_", "-")
        if not name or name in seen:
            continue
        try:
            dist = metadata.distribution(name)
        except metadata.PackageNotFoundError:
            continue
        seen.add(name)
        for req in dist.requires or ():
            if "extra ==" in req:
                continue
            todo.append(req)
    return seen


def installed_sizes() -> dict[str, float]:
    project = metadata.distribution("cubesat-rl-pipeline")
    reqs = project.requires or []
    runtime = [r for r in reqs if "extra ==" not in r]
    ground = runtime + [r.split(";")[0] for r in reqs if 'extra == "ground"' in r]
    sizes = {}
    for label, roots in (("flight", runtime), ("training", ground)):
        names = _closure(roots)
        sizes[label] = sum(_dist_size(metadata.distribution(n)) for n in names) / 2**20
        sizes[f"{label}_packages"] = len(names)
    sizes["torch"] = _dist_size(metadata.distribution("torch")) / 2**20
    return sizes


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--records", type=int, default=2000)
    parser.add_argument("--mission", default="lime", help="A mission of missions/ (twou: every "
                        "telemetry conversion: quaternion, raw counts, clock, housekeeping)")
    parser.add_argument("--algorithm", default="ppo", choices=["ppo", "a2c", "dqn",
                        "maskable_ppo", "rule_based", "recurrent_ppo"],
                        help="Whose bundle to serve")
    parser.add_argument("--source", choices=("file", "udp"), default="file",
                        help="replay the file, or send its records as localhost UDP datagrams")
    parser.add_argument("--rate", type=float, default=200.0, help="UDP: records per second")
    parser.add_argument("--phases", action="store_true", help="also time each part of the cycle")
    parser.add_argument("--compare", type=Path, help="another tree to serve with, alternating")
    parser.add_argument("--runs", type=int, default=3, help="--compare: runs of each tree")
    parser.add_argument("--hash", action="store_true", help="--compare: hash each tree's "
                        "decisions, events and outbox on a deterministic replay instead")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        mission, built, telemetry, n = build(tmp, args.records, args.mission, args.algorithm)
        if args.compare is not None and args.hash:
            hostile = hostile_copy(telemetry, tmp / "hostile.jsonl")
            for label, path in (("clean", telemetry), ("hostile", hostile)):
                for tree in (ROOT, args.compare.resolve()):
                    print(f"  replay {label:7s} {tree}: "
                          f"{replay_hashes(built.archive, path, tmp, tree)}", flush=True)
            return
        if args.compare is not None:
            print(f"onboard cycle, {mission.name}, {n} records, source {args.source}: this tree "
                  f"vs {args.compare}, alternating", flush=True)
            runs = compare(built.archive, telemetry, tmp, args.compare.resolve(), args.runs,
                           args.source, args.rate)
            print(f"  median of {args.runs} runs: this {statistics.median(runs['this']):.0f} us, "
                  f"other {statistics.median(runs['other']):.0f} us")
            return
        serve = serve_figures(built.archive, telemetry, tmp / "outbox", source=args.source,
                              rate=args.rate)
        phases = phase_times(built.archive, telemetry, tmp / "outbox-phases") if args.phases else None
        forward = time_forward(mission, built)
    sizes = installed_sizes()
    final = serve["final"]
    where = "replayed file" if args.source == "file" else f"UDP datagrams at {args.rate:g}/s"
    kind = (f"{mission.observation_spec.size}-64-64-{len(mission.action_spec.actions)} MLP"
            if args.algorithm != "rule_based" else "the rule")
    if args.algorithm == "recurrent_ppo":
        r = mission.train.recurrent
        kind = (f"LSTM {r.lstm_layers}x{r.lstm_hidden_size}, then 64-64-"
                f"{len(mission.action_spec.actions)}, state carried")
    print(f"onboard benchmark ({mission.name}, {args.algorithm}: {kind}, {n} twin records as "
          f"{where}, sink: downlink encoder)")
    print(f"  serve: median cycle (translate + infer + encode) {final['median_cycle_us']:.0f} us"
          f" over the last {min(final['cycles'], 1000)} cycles; {final['refused']} refused, "
          f"{final.get('dropped', 0)} dropped")
    print(f"  serve: peak resident memory {final['max_rss_kib'] / 1024:.1f} MiB "
          f"(whole process, wall {serve['wall_s']:.1f} s incl. start-up)")
    if phases is not None:
        print("  cycle parts, median us (in this process): " + ", ".join(
            f"{k} {v:.1f}" for k, v in phases.items()) + " (sum: all but policy, which "
            "recommend runs again)")
    if "torch" in forward:
        print(f"  forward pass, one observation, same process: numpy {forward['numpy']:.1f} us, "
              f"torch {forward['torch']:.1f} us, SB3 predict {forward['sb3_predict']:.1f} us "
              f"(torch / numpy = {forward['torch'] / forward['numpy']:.1f}x)")
    else:
        what = "one step" if args.algorithm == "recurrent_ppo" else "one observation"
        print(f"  policy, {what}, same process: numpy {forward['numpy']:.1f} us")
    print(f"  installed size: flight runtime {sizes['flight']:.1f} MiB "
          f"({sizes['flight_packages']} distributions) vs training env {sizes['training']:.0f} "
          f"MiB ({sizes['training_packages']}); ratio {sizes['training'] / sizes['flight']:.0f}x; "
          f"torch alone {sizes['torch']:.0f} MiB")


if __name__ == "__main__":
    main()
