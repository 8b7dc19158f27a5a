"""The operations ledger's figures: ingest rate, a six-month ledger's queries, a phase-5 month.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/ops.py ingest [--days 30]
    PYTHONPATH=$PWD .venv/bin/python benchmarks/ops.py ledger [--days 182.5]
    PYTHONPATH=$PWD .venv/bin/python benchmarks/ops.py campaign [--days 30]

``ingest``: lime's trained agent (``tests/data/lime_agent``) served in process on a twin
rollout of ``--days``; its outbox ingested into a fresh SQLite ledger (decisions/s, packets
decoded included), then again (the idempotent no-op).

``ledger``: a six-month ledger (:func:`tests.pipeline.ops.sample_ledger.sample_ledger`, through
the real ingest path) and the median time of the reads a console page makes: pending, the
fast status, the full status (every reviewed row, hashed), the timeline, one decision.

``campaign``: the issue's done-when on lime: an emulated ``--days`` phase-5 campaign with a
scripted operator (``pipeline.emulate.phase5``), then status, promotion of an action that meets
lime's ``trust:`` criteria, a day of it commanded autonomously while the others wait, the
demotion, a day more. Prints the summary (also in ``<tmp>/work/phase5.json``).
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path


def _median_ms(fn, n: int = 7) -> float:
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(times)


def ingest(days: float) -> None:
    from pipeline.ops.ledger import Ledger
    from schemas.loader import load_mission
    from tests.pipeline.ops.conftest import fly, make_bundle

    mission = load_mission("missions/lime.yaml")
    scales = {c.name: c.scale for c in mission.observation_spec.components}
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        bundle = make_bundle(root, mission, root / "keys", trained=True)
        outbox = fly(bundle, mission, root / "outbox", days, own_policy=True)
        ledger = Ledger.open(root / "ops")
        t0 = time.perf_counter()
        first = ledger.ingest([outbox], mission.trust.outcome_decisions, scales)
        t1 = time.perf_counter()
        again = ledger.ingest([outbox], mission.trust.outcome_decisions, scales)
        t2 = time.perf_counter()
        print(f"ingest: {first.decisions_new} decisions, {first.commands_new} commands, "
              f"{len(list(outbox.glob('*.pkt')))} packets in {t1 - t0:.2f} s: "
              f"{first.decisions_new / (t1 - t0):.0f} decisions/s (decode included)")
        print(f"again:  {again.decisions_new} new in {t2 - t1:.2f} s "
              f"({again.decisions_read / (t2 - t1):.0f} decisions/s checked), changed={again.changed}")


def ledger_reads(days: float) -> None:
    from schemas.loader import load_mission
    from tests.pipeline.ops.sample_ledger import sample_ledger

    mission = load_mission("missions/lime.yaml")
    names = mission.action_spec.names
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        led = sample_ledger(f"sqlite:///{tmp}/ledger.sqlite", mission, days=days)
        built = time.perf_counter() - t0
        counts = led.counts()
        print(f"ledger: {days:g} days, {counts['decisions']} decisions, {counts['approvals']} "
              f"approvals, {counts['rejections']} rejections, built in {built:.1f} s")
        some = led.pending(limit=1)[0]["id"]
        for label, fn in (
            ("pending(50)", lambda: led.pending(50)),
            ("status (fast)", lambda: led.per_action_status(mission.trust, names, rows=False)),
            ("status (rows, hashed)", lambda: led.per_action_status(mission.trust, names)),
            ("timeline(200)", lambda: led.timeline(200)),
            ("decision(id)", lambda: led.decision(some)),
        ):
            print(f"  {label:24s} {_median_ms(fn):8.1f} ms (median of 7)")


def campaign(days: float, pass_every: int, after_days: float) -> None:
    from pipeline.ops.scripted import ScriptedOperator
    from pipeline.phase5 import phase5
    from schemas.loader import load_mission
    from tests.pipeline.ops.conftest import make_bundle

    mission = load_mission("missions/lime.yaml")
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        bundle = make_bundle(root, mission, root / "keys", trained=True)
        operator = ScriptedOperator("alice", {"charge": 0.02, "desaturate": 0.05}, seed=1)
        result = phase5(mission, bundle, root / "work", ops_dir=root / "ops", key=root / "keys",
                        operator=operator, seed=3, days=days, pass_every=pass_every,
                        after_days=after_days, log=print)
        print(json.dumps(result, indent=1, default=str))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("what", choices=("ingest", "ledger", "campaign"))
    parser.add_argument("--days", type=float, default=None)
    parser.add_argument("--pass-every", type=int, default=72)
    parser.add_argument("--after-days", type=float, default=1.0)
    args = parser.parse_args()
    if args.what == "ingest":
        ingest(args.days or 30.0)
    elif args.what == "ledger":
        ledger_reads(args.days or 182.5)
    else:
        campaign(args.days or 30.0, args.pass_every, args.after_days)


if __name__ == "__main__":
    main()
