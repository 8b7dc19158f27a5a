"""A long ledger in seconds, for the console's page-load figure and its tests.

:func:`sample_ledger` fills a ledger through the real ingest path
(:func:`pipeline.ops.ingest.ingest_tables`) with a synthetic decoded downlink of ``days`` of
lime decisions (every ``decision_interval``): probabilities, observation and telemetry columns
shaped like the decoder's output, a command event for each decision of an autonomous action,
a gap now and then, and a scripted operator's reviews of every recommendation. The numbers are
plausible, not flown: for figures about the ledger and the console, never about the agent.

    from tests.pipeline.ops.sample_ledger import sample_ledger
    ledger = sample_ledger(f"sqlite:///{tmp_path}/ledger.sqlite", mission, days=182.5)
"""

from __future__ import annotations

import json

import numpy as np
import polars as pl

from pipeline.ops.ingest import Tables, ingest_tables
from pipeline.ops.ledger import Ledger
from pipeline.ops.scripted import ScriptedOperator

LAYOUT_ID = 0x5A4D1E


def sample_tables(mission, days: float, seed: int = 0, autonomous: tuple[str, ...] = (),
                  start_s: float = 0.0) -> Tables:
    """A decoded downlink of ``days`` of decisions (see the module docstring)."""
    rng = np.random.default_rng(seed)
    dt = mission.episode.decision_interval
    n = int(days * 86400.0 / dt)
    t = start_s + np.arange(n) * dt
    names = list(mission.action_spec.names)
    logits = rng.normal(size=(n, len(names))) * 2.0
    probs = np.exp(logits) / np.exp(logits).sum(axis=1, keepdims=True)
    probs = np.round(probs, 3)
    action = np.array(names, dtype=object)[probs.argmax(axis=1)]
    auth = np.where(np.isin(action, list(autonomous)), "autonomous", "recommend")
    cols: dict[str, object] = {
        "cycle": np.arange(n, dtype=np.int64), "time [s]": t, "action": action.tolist(),
        **{f"prob.{a} [1]": probs[:, i] for i, a in enumerate(names)},
        "authority": auth.tolist(),
        "approval": np.where(auth == "autonomous", "autonomous", "pending").tolist(),
        "problems": [[] for _ in range(n)],
        "layout_id": np.full(n, LAYOUT_ID, np.int64), "run": np.zeros(n, np.int64),
    }
    phase = 2 * np.pi * t / 5640.0  # a 94 min orbit
    for c in mission.observation_spec.components:
        if c.feature == "battery_charge_fraction":
            v = 0.6 + 0.3 * np.sin(phase) + rng.normal(0, 0.01, n)
        elif c.feature == "wheel_speed_fraction":
            v = 0.4 * np.sin(phase / 7 + len(c.name)) + rng.normal(0, 0.01, n)
        else:
            v = rng.normal(0, 0.3, n)
        cols[f"obs.{c.name} [1]"] = np.round(v / c.scale, 4)
    for name, col in mission.telemetry.columns.items():
        cols[f"tlm.{name} [{col.unit or '1'}]"] = np.round(rng.normal(0, 1, n), 3)
    decisions = pl.DataFrame(cols)
    auto = np.flatnonzero(auth == "autonomous")
    events = pl.DataFrame(
        {"time [s]": t[auto], "kind": ["command"] * len(auto),
         "detail": [json.dumps({"cycle": int(i), "action": action[i],
                                "action_index": names.index(action[i])}) for i in auto],
         "apid": np.full(len(auto), 0x110), "seq": np.arange(len(auto)),
         "onboard clock [s]": t[auto], "run": np.zeros(len(auto), np.int64)},
        schema={"time [s]": pl.Float64, "kind": pl.String, "detail": pl.String,
                "apid": pl.Int64, "seq": pl.Int64, "onboard clock [s]": pl.Float64,
                "run": pl.Int64})
    gaps = [{"apid": 0x102, "stream": "tier 2", "after_seq": k, "before_seq": k + 2,
             "missing": 1, "after_time_s": float(start_s + k * 6 * 3600.0),
             "before_time_s": float(start_s + (k + 2) * 6 * 3600.0)}
            for k in range(10, int(days * 4), 37)]
    return Tables(decisions, events, gaps, {})


def sample_ledger(url: str, mission, days: float = 182.5, seed: int = 0,
                  disagree: dict[str, float] | None = None, keep_pending: int = 12) -> Ledger:
    """A ledger holding ``days`` of decisions, every recommendation but the last
    ``keep_pending`` reviewed by a scripted operator (the console has something to show)."""
    ledger = Ledger(url)
    tables = sample_tables(mission, days, seed)
    ingest_tables(ledger.engine, tables, f"sample ledger, {days:g} days, seed {seed}",
                  mission.trust.outcome_decisions,
                  {c.name: c.scale for c in mission.observation_spec.components})
    operator = ScriptedOperator("sample", disagree if disagree is not None else
                                {"charge": 0.02, "desaturate": 0.05}, seed)
    pending = ledger.pending(limit=10_000_000)
    todo = pending[keep_pending:]
    reviews = []
    for r in reversed(todo):
        v = operator.verdict(r["cycle"], r["action"], r["probs"])
        reviews.append((r["id"], "approve" if v.approve else "reject", v.reason, None))
    ledger.record_reviews(reviews, operator.name)
    return ledger
