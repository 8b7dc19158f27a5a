"""The ledger on a real outbox: idempotent ingest, gaps, reviews, promote refused then accepted."""

from __future__ import annotations

import json
import shutil

import pytest
import sqlalchemy as sa

from pipeline.ops import db
from pipeline.ops.db import LedgerError
from pipeline.ops.ledger import Ledger
from schemas.trust import Trust


def scales(mission):
    return {c.name: c.scale for c in mission.observation_spec.components}


def dump(ledger: Ledger) -> dict[str, list]:
    """Every row of every table but the wall-clock stamps (what "the same ledger" means)."""
    out = {}
    with ledger.engine.connect() as conn:
        for t in db._V1:
            cols = [c for c in t.c if not c.name.endswith("_utc")]
            out[t.name] = [tuple(r) for r in conn.execute(sa.select(*cols).order_by(*t.primary_key))]
    return out


@pytest.fixture
def ledger(tmp_path):
    led = Ledger.open(tmp_path / "ops")
    yield led
    led.close()


def test_ingest_a_real_outbox_twice_gives_the_same_ledger(flown, ledger):
    first = ledger.ingest([flown.outbox], 6, scales(flown.mission))
    assert first.decisions_new == first.decisions_read == 288 + 1  # a day at 300 s, both ends
    assert first.unkeyed == 0 and first.changed
    before = dump(ledger)
    again = ledger.ingest([flown.outbox], 6, scales(flown.mission))
    assert not again.changed and again.decisions_new == 0 and again.ingest_id is None
    assert dump(ledger) == before
    # lime recommends everything: every decision is pending, none commanded
    assert ledger.counts()["commands"] == 0
    pending = ledger.pending(limit=1000)
    assert len(pending) == 289 and pending[0]["superseded"] is False
    assert all(p["superseded"] for p in pending[1:])
    row = ledger.decision(pending[-1]["id"])
    assert 0.0 <= row["battery_fraction"] <= 1.0 and row["bundle"]
    assert set(row["probs"]) == set(flown.mission.action_spec.names)


def test_gaps_are_recorded_as_gaps(flown, ledger, tmp_path):
    damaged = tmp_path / "damaged"
    shutil.copytree(flown.outbox, damaged)
    lost = sorted(damaged.glob("*_100_*.pkt"))[1]  # the second tier-0 packet
    lost.unlink()
    report = ledger.ingest([damaged], 6, scales(flown.mission))
    assert report.gaps_new == 1
    gap = [x for x in ledger.timeline(limit=1000) if x["kind"] == "gap"][0]
    assert gap["apid"] == 0x100 and gap["missing"] == 1
    assert report.unkeyed > 0 or report.decisions_new < 289  # that window's rows have no key
    # the full outbox later: the missing decisions arrive, the gap stays on record
    full = ledger.ingest([flown.outbox], 6, scales(flown.mission))
    assert full.decisions_new == 289 - report.decisions_new and full.gaps_new == 0
    assert ledger.counts()["gaps"] == 1


def test_a_decoded_parquet_table_ingests_like_its_outbox(flown, ledger, tmp_path):
    from pipeline.downlink.decode import decode, write_tables

    tables = write_tables(decode([flown.outbox]), tmp_path / "pass.parquet")
    report = ledger.ingest([tables["decisions"]], 6, scales(flown.mission))
    assert report.decisions_new == 289
    other = Ledger(f"sqlite:///{tmp_path / 'other.sqlite'}")
    other.ingest([flown.outbox], 6, scales(flown.mission))
    a, b = dump(ledger), dump(other)
    assert a["decisions"] == b["decisions"]
    with pytest.raises(LedgerError, match="events.parquet is missing"):
        (tmp_path / "pass.events.parquet").unlink()
        ledger.ingest([tables["decisions"]], 6)


def test_reviews_are_recorded_once_with_their_reason(flown, ledger):
    ledger.ingest([flown.outbox], 6, scales(flown.mission))
    a, b = ledger.pending(limit=2)
    with pytest.raises(LedgerError, match="needs a reason"):
        ledger.record_review(a["id"], "reject", "alice", "  ")
    with pytest.raises(LedgerError, match="verdict"):
        ledger.record_review(a["id"], "maybe", "alice")
    with pytest.raises(LedgerError, match="no decision 999999"):
        ledger.record_review(999999, "approve", "alice")
    row = ledger.record_review(a["id"], "reject", "alice", "wheel 2 runs hot")
    assert row["verdict"] == "rejected" and row["reason"] == "wheel 2 runs hot"
    with pytest.raises(LedgerError, match="already rejected by alice"):
        ledger.record_review(a["id"], "approve", "bob")
    ledger.record_review(b["id"], "approve", "bob", approval_file="up/approvals-1")
    assert {p["id"] for p in ledger.pending(limit=1000)}.isdisjoint({a["id"], b["id"]})
    assert ledger.decision(b["id"])["review"]["operator"] == "bob"
    assert ledger.verdicts([a["id"], b["id"]]) == {a["id"]: "rejected", b["id"]: "approved"}


def test_the_schema_is_versioned(tmp_path):
    url = f"sqlite:///{tmp_path / 'l.sqlite'}"
    led = Ledger(url)
    with led.engine.connect() as conn:
        assert db.current_version(conn) == db.SCHEMA_VERSION
    assert db.migrate(led.engine) == db.SCHEMA_VERSION  # again: nothing to do
    with led.engine.begin() as conn:
        conn.execute(db.schema_version.insert().values(version=db.SCHEMA_VERSION + 1,
                                                       description="future", applied_utc="x"))
    led.close()
    with pytest.raises(LedgerError, match="newer than this software"):
        Ledger(url)


def test_promote_is_refused_until_every_criterion_holds_then_demote(flown, ledger, tmp_path):
    from pipeline.ops.promote import demote, promote, replay, status
    from schemas.update import MANIFEST_NAME, RuntimeConfigUpdate

    ledger.ingest([flown.outbox], 6, scales(flown.mission))
    counts = {}
    for p in ledger.pending(limit=1000):
        counts[p["action"]] = counts.get(p["action"], 0) + 1
    action = max(counts, key=counts.get)
    trust = Trust(actions={action: {"min_reviewed": 20, "min_agreement": 0.9,
                                    "max_rejections_last": {"count": 0, "window": "6 hour"},
                                    "min_days_recommend": 0.5, "requires_gate": True}})
    kwargs = dict(bundle=flown.bundle, key=flown.keys, uplink=tmp_path / "uplink", operator="lead")
    with pytest.raises(LedgerError, match="refused, criteria not met: min_reviewed: 20 more"):
        promote(ledger, trust, action, **kwargs)
    mine = [p for p in ledger.pending(limit=1000, action=action)]
    for p in mine[:25]:
        ledger.record_review(p["id"], "approve", "alice")
    by = {s.action: s for s in status(ledger, trust, flown.bundle)}
    assert by[action].eligible, by[action].missing
    others = [a for a in flown.mission.action_spec.names if a != action]
    assert all(not by[a].eligible and by[a].phase == "recommend" for a in others)
    with pytest.raises(LedgerError, match="no action 'drfit'.*did you mean 'drift'"):
        promote(ledger, trust, "drfit", **kwargs)
    change = promote(ledger, trust, action, **kwargs)
    manifest = json.loads((change.update_dir / MANIFEST_NAME).read_text())
    cfg = RuntimeConfigUpdate.model_validate_json(
        (change.update_dir / "runtime_config.json").read_text())
    assert cfg.authority.of(action) == "autonomous"
    assert all(cfg.authority.of(a) == "recommend" for a in others)
    assert cfg.phases[action].evidence == change.evidence_hash
    assert manifest["kind"] == "config" and manifest["version"] == change.update_version
    assert ledger.phases(flown.mission.action_spec.names)[action] == "autonomous"
    with pytest.raises(LedgerError, match="autonomous already"):
        promote(ledger, trust, action, **kwargs)
    audit = replay(ledger, change.promotion_id)
    assert audit["hash_matches"] and audit["eligible_again"]
    back = demote(ledger, trust, action, **kwargs, reason="test")
    assert back.update_version > change.update_version
    cfg = RuntimeConfigUpdate.model_validate_json(
        (back.update_dir / "runtime_config.json").read_text())
    assert cfg.authority.of(action) == "recommend"
    assert ledger.phases(flown.mission.action_spec.names)[action] == "recommend"
    with pytest.raises(LedgerError, match="recommend already"):
        demote(ledger, trust, action, **kwargs)
    # after the demotion the action starts over: its old reviews no longer count
    again = {s.action: s for s in status(ledger, trust, flown.bundle)}[action]
    assert not again.eligible and again.counts["reviewed"] < 20


def test_a_fast_status_agrees_with_the_full_one(flown, ledger):
    ledger.ingest([flown.outbox], 6, scales(flown.mission))
    rows = ledger.pending(limit=1000)
    ledger.record_reviews([(r["id"], "reject" if i % 7 == 0 else "approve", "rule", None)
                           for i, r in enumerate(rows)], "alice")
    trust = Trust(actions={a: {"min_reviewed": 5} for a in flown.mission.action_spec.names})
    names = flown.mission.action_spec.names
    full = ledger.per_action_status(trust, names)
    fast = ledger.per_action_status(trust, names, rows=False)
    for a, b in zip(full, fast, strict=True):
        assert a.criteria == b.criteria and a.counts == b.counts and a.demote_flags == b.demote_flags
    assert sum(s.counts["rejected"] for s in full) == len(rows[::7])
