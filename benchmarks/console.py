"""Console page load with a six-month ledger.

Builds a lime world (keys, bundle, validate report) whose ledger holds six months of synthetic
downlink at lime's decision interval (300 s: 52,416 decisions, through the real ingest), with
the operators' reviews of every decision older than the last day (95 % approved, 5 % rejected
with a reason; the ledger's batch review), then times each page through the
app in-process (Starlette's TestClient: routing, the ledger's queries, attribution of the
recommendations shown, template rendering; no network): the first load and the median of the
warm ones.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/console.py [--days 182]
"""

from __future__ import annotations

import argparse
import re
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

PAGES = ("/pending", "/actions", "/bundle")


def review_in_bulk(ledger, before_s: float, seed: int = 0) -> int:
    """Review every recommendation older than ``before_s``: 95 % approved, 5 % rejected with a
    reason (the ledger's batch review, one transaction per 5,000)."""
    import numpy as np
    import sqlalchemy as sa

    from pipeline.ops import db

    d = db.decisions
    with ledger.engine.connect() as conn:
        ids = [r.id for r in conn.execute(sa.select(d.c.id).where(
            d.c.authority == "recommend", d.c.time_s < before_s))]
    rejected = np.random.default_rng(seed).random(len(ids)) < 0.05
    reviews = [(i, "reject", "scripted: the pass ends before it completes", None) if r
               else (i, "approve", "", None) for i, r in zip(ids, rejected, strict=True)]
    for start in range(0, len(reviews), 5000):
        ledger.record_reviews(reviews[start:start + 5000], "ana")
    return len(ids)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--days", type=float, default=182.0)
    ap.add_argument("--runs", type=int, default=7)
    args = ap.parse_args()

    from fastapi.testclient import TestClient

    from pipeline.ops.console.app import create_app
    from pipeline.ops.console.settings import ConsoleSettings
    from pipeline.ops.ledger import Ledger
    from pipeline.signing import OPERATORS_DIR
    from schemas.loader import load_mission
    from tests.pipeline.ops import console_world as cw

    mission = load_mission(Path(__file__).resolve().parents[1] / "missions" / "lime.yaml")
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        world = cw.build_world(Path(tmp), mission, days=args.days,
                               period_s=mission.episode.decision_interval,
                               trust=cw.small_trust())
        built = time.perf_counter() - t0
        last_s = world.decisions * mission.episode.decision_interval
        ledger = Ledger(world.ledger_url)
        reviewed = review_in_bulk(ledger, last_s - 86400.0)
        counts = ledger.counts()
        print(f"ledger: {args.days:g} days, {counts['decisions']} decisions, "
              f"{counts['approvals']} approvals, {counts['rejections']} rejections "
              f"({reviewed} reviewed in bulk); built in {built:.1f} s")
        settings = ConsoleSettings(
            mission=world.mission, ledger_url=world.ledger_url, bundle=world.bundle,
            uplink_dir=Path(tmp) / "uplink", operator_keys=world.keys / OPERATORS_DIR,
            session_secret="benchmark secret " * 3, update_key=world.keys,
            validate_dir=world.validate_dir)
        with TestClient(create_app(settings, ledger=ledger), base_url="http://127.0.0.1") as c:
            token = re.search(r'name="csrf" value="([^"]+)"', c.get("/login").text).group(1)
            c.post("/login", data={"operator": cw.OPERATOR, "password": cw.PASSWORD,
                                   "csrf": token})
            for path in PAGES:
                t0 = time.perf_counter()
                r = c.get(path)
                first = (time.perf_counter() - t0) * 1e3
                assert r.status_code == 200 and "Sign out" in r.text, (path, r.status_code)
                warm = []
                for _ in range(args.runs):
                    t0 = time.perf_counter()
                    c.get(path)
                    warm.append((time.perf_counter() - t0) * 1e3)
                print(f"{path:10s} first {first:7.1f} ms   warm median {statistics.median(warm):7.1f} ms"
                      f"   ({len(r.content) / 1024:.0f} KiB)")
            # one approval changes the ledger: the per-action status is computed again
            page = c.get("/pending").text
            token = re.search(r'name="csrf" value="([^"]+)"', page).group(1)
            pid = re.search(r'id="decision-(\d+)"', page).group(1)
            t0 = time.perf_counter()
            r = c.post("/pending/approve", data={"id": pid, "csrf": token})
            approve_ms = (time.perf_counter() - t0) * 1e3
            assert "approval file ready" in r.text, r.text[:400]
            t0 = time.perf_counter()
            stale = 'id="stale"' in c.get("/actions").text
            after_ms = (time.perf_counter() - t0) * 1e3
            t0 = time.perf_counter()
            while 'id="stale"' in c.get("/actions").text:
                time.sleep(0.2)
            print(f"approve one (sign, record, next page) {approve_ms:7.1f} ms; /actions after "
                  f"it {after_ms:7.1f} ms ({'stale figures, ' if stale else ''}criteria weighed "
                  f"again in the background in {time.perf_counter() - t0:.1f} s more)")
        ledger.close()


if __name__ == "__main__":
    main()
