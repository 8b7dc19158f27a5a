"""Helpers of the approval tests: a bundle with two operators, decisions, signed approvals."""

from __future__ import annotations

from pathlib import Path

from schemas.update import Approval
from tests.flight_bundle.updates.kit import FAST, build_bundle, drop, make_watcher, record

OPERATORS = ("alice", "bob")


def approval_kit(tmp_path: Path, mission, limits=FAST) -> dict:
    """Ground keys (the update key, alice's and bob's approval keys), a bundle listing the
    operators, an exchange directory."""
    from pipeline.signing import keygen, operator_keygen

    keys = tmp_path / "keys"
    keygen(keys)
    for name in OPERATORS:
        operator_keygen(keys, name)
    bundle = build_bundle(tmp_path, mission, keys, limits=limits)
    exchange = tmp_path / "exchange"
    exchange.mkdir()
    return {"tmp": tmp_path, "keys": keys, "bundle": bundle, "exchange": exchange,
            "mission": mission}


def operator_key(kit: dict, name: str) -> Path:
    return kit["keys"] / "operators" / f"{name}.secret"


def run_cycles(runtime, n: int, t0: float = 0.0, dt: float = 10.0) -> list[dict]:
    """``n`` cycles of lime telemetry; returns their decision records."""
    return [runtime.cycle(record(t0 + dt * (i + 1))).decision for i in range(n)]


def approve(decision: dict, operator: str = "alice", expires_in_s: float = 600.0,
            **override) -> Approval:
    """An approval of ``decision`` (fields overridable, e.g. ``cycle=...``)."""
    from pipeline.ops.approvals import approval_for

    a = approval_for(decision, operator, expires_in_s)
    return a.model_copy(update=override) if override else a


_counter = [0]


def send(kit: dict, approvals: list[Approval], operator: str = "alice", key: Path | None = None,
         name: str | None = None, **kw) -> Path:
    """Sign ``approvals`` with ``operator``'s key (or ``key``) and drop them in the exchange."""
    from pipeline.ops.approvals import make_approvals

    _counter[0] += 1
    out = kit["tmp"] / "uplink" / (name or f"approvals-{_counter[0]}")
    make_approvals(kit["bundle"], approvals, key or operator_key(kit, operator), out, **kw)
    return drop(out, kit["exchange"])


def watcher_for(kit: dict, clock=None):
    return make_watcher(kit, clock=clock)


def send_unchecked(kit: dict, approvals: list[Approval], operator: str = "alice",
                   name: str | None = None) -> Path:
    """As :func:`send`, past the ground's checks (what a faulty ground could uplink)."""
    import json

    from pipeline.signing import sign_update

    _counter[0] += 1
    out = kit["tmp"] / "uplink" / (name or f"unchecked-{_counter[0]}")
    body = json.dumps({"approvals": [a.model_dump(mode="json") for a in approvals]}).encode()
    sign_update("approval", {"approvals.json": body}, bundle=kit["bundle"],
                key=operator_key(kit, operator), out_dir=out, version=_counter[0], check=False)
    return drop(out, kit["exchange"])
