"""Onboard runtime figures: cycle time, inference time, serving memory, installed size.

    .venv/bin/python benchmarks/onboard.py [--records 2000] [--mission lime] [--algorithm ppo]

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
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import tempfile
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


def serve_figures(bundle: Path, telemetry: Path, outbox: Path) -> dict:
    start = time.perf_counter()
    proc = subprocess.run(
        [sys.executable, "-m", "flight_bundle.onboard_cli", "serve", str(bundle), "--telemetry",
         str(telemetry), "--outbox", str(outbox), "--outbox-format", "ccsds"],
        capture_output=True, text=True, cwd=ROOT, timeout=600,
    )
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(f"serve failed: {proc.stderr}")
    healths = [json.loads(line.split(" ", 1)[1]) for line in proc.stderr.splitlines()
               if line.startswith("health ")]
    return {"final": healths[-1], "wall_s": wall}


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
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp_name:
        tmp = Path(tmp_name)
        mission, built, telemetry, n = build(tmp, args.records, args.mission, args.algorithm)
        serve = serve_figures(built.archive, telemetry, tmp / "outbox")
        forward = time_forward(mission, built)
    sizes = installed_sizes()
    final = serve["final"]
    kind = (f"{mission.observation_spec.size}-64-64-{len(mission.action_spec.actions)} MLP"
            if args.algorithm != "rule_based" else "the rule")
    if args.algorithm == "recurrent_ppo":
        r = mission.train.recurrent
        kind = (f"LSTM {r.lstm_layers}x{r.lstm_hidden_size}, then 64-64-"
                f"{len(mission.action_spec.actions)}, state carried")
    print(f"onboard benchmark ({mission.name}, {args.algorithm}: {kind}, {n} replayed twin "
          "records, sink: downlink encoder)")
    print(f"  serve: median cycle (translate + infer + encode) {final['median_cycle_us']:.0f} us"
          f" over the last {min(final['cycles'], 1000)} cycles; {final['refused']} refused")
    print(f"  serve: peak resident memory {final['max_rss_kib'] / 1024:.1f} MiB "
          f"(whole process, wall {serve['wall_s']:.1f} s incl. start-up)")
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
