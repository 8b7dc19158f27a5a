"""One ranking of trained policies: the validate gate first, then survival, then return.

``pipeline tune`` ranks its trials with it and the validate stage its seeds (``train.seeds``
listing several): gate passed, then fewest failed checks, then the agent's six-month survival
minus the rule-based policy's, then the held-out mean return.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Standing:
    """What a policy's ranking reads.

    Attributes:
        complete: It ran to the end (a pruned or failed trial ranks below every complete one).
        gate_passed: The validate gate's verdict (None: not gated).
        failed_checks: Gate checks it failed.
        checks: Gate checks in all.
        agent_survival: Its survival rate on the validate stage's episodes.
        rule_survival: The rule-based policy's on the same episodes.
        mean_return: Its held-out mean return (the train stage's evaluation).
    """

    complete: bool = True
    gate_passed: bool | None = None
    failed_checks: int | None = None
    checks: int | None = None
    agent_survival: float | None = None
    rule_survival: float | None = None
    mean_return: float | None = None

    @property
    def margin(self) -> float | None:
        """Survival over the rule's (None when either is unknown)."""
        if self.agent_survival is None or self.rule_survival is None:
            return None
        return self.agent_survival - self.rule_survival


def _num(x: float | None) -> float:
    return -math.inf if x is None or math.isnan(x) else float(x)


def rank_key(s: Any) -> tuple:
    """Sort key, best last, of a :class:`Standing` (or anything with its attributes): complete,
    gate passed, fewest failed checks, survival margin over the rule, mean return."""
    return (bool(s.complete), bool(s.gate_passed), -_num(s.failed_checks), _num(s.margin),
            _num(s.mean_return))


def standing_from_report(report: dict[str, Any], mean_return: float | None = None) -> Standing:
    """A validate report's standing (``report.json``): its gate and the first engine's survival
    of the agent and the rule-based policy."""
    gate = report.get("gate", {})
    checks = gate.get("checks", {})
    agent = rule = None
    for surv in report.get("survival", {}).values():  # the first engine's six-month episodes
        policies = surv.get("policies", {})
        if "agent" in policies and "rule_based" in policies:
            agent = policies["agent"]["survival_rate"]
            rule = policies["rule_based"]["survival_rate"]
            break
    return Standing(complete=True, gate_passed=bool(gate.get("passed")),
                    failed_checks=sum(not ok for ok in checks.values()), checks=len(checks),
                    agent_survival=agent, rule_survival=rule, mean_return=mean_return)


def failed_names(report: dict[str, Any]) -> list[str]:
    """The gate checks a report failed, by name."""
    return [name for name, ok in report.get("gate", {}).get("checks", {}).items() if not ok]


@dataclass(frozen=True)
class SeedCandidate:
    """A seed's best checkpoint, as the train stage's ``seeds.csv`` lists it.

    Attributes:
        seed: The training seed.
        checkpoint: Its best checkpoint, relative to the train dir.
        survival_rate: That checkpoint's held-out survival (the train stage's evaluation).
        mean_return: Its held-out mean return.
    """

    seed: int
    checkpoint: str
    survival_rate: float
    mean_return: float


def seed_candidates(train_dir: Any) -> list[SeedCandidate]:
    """The seeds of a train stage's output (none for a run without ``seeds.csv``)."""
    from pathlib import Path

    from pipeline.training.checkpoints import read_csv

    return [SeedCandidate(int(r["seed"]), r["checkpoint"], float(r["survival_rate"]),
                          float(r["mean_return"]))
            for r in read_csv(Path(train_dir) / "seeds.csv")]


def choose(standings: dict[int, Standing]) -> int:
    """The best seed by :func:`rank_key` (on a tie, the first listed)."""
    best = None
    for seed, s in standings.items():
        if best is None or rank_key(s) > rank_key(standings[best]):
            best = seed
    if best is None:
        raise ValueError("no seeds to choose from")
    return best


def why_chosen(seed: int, standings: dict[int, Standing]) -> str:
    """In words: what put ``seed`` first (the first ranking term that separates it from the
    runner-up)."""
    others = sorted((s for k, s in standings.items() if k != seed), key=rank_key, reverse=True)
    best = standings[seed]
    if not others:
        return f"seed {seed} is the only seed"
    nxt = others[0]
    if bool(best.gate_passed) != bool(nxt.gate_passed):
        return f"seed {seed} passes the gate, the next best does not"
    if _num(best.failed_checks) != _num(nxt.failed_checks):
        return (f"seed {seed} fails the fewest gate checks ({best.failed_checks} against "
                f"{nxt.failed_checks})")
    lead = "passes the gate" if best.gate_passed else f"fails {best.failed_checks} checks"
    if _num(best.margin) != _num(nxt.margin):
        return (f"seed {seed} {lead} as the next best does, with the larger survival margin "
                f"over the rule ({_pct(best.margin)} against {_pct(nxt.margin)})")
    if _num(best.mean_return) != _num(nxt.mean_return):
        return (f"seed {seed} {lead} with the same survival margin as the next best, and the "
                f"higher mean return ({best.mean_return:.3f} against {nxt.mean_return:.3f})")
    return f"seed {seed} ties with the next best on every term and is listed first"


def _pct(x: float | None) -> str:
    return "n/a" if x is None else f"{100 * x:+.0f} %"
