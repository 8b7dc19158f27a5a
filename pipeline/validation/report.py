"""The gate and the report: ``report.json`` (every number) and ``report.md`` (for a person).

Gate keys (the bundle stage reads these; keep them stable)::

    report["gate"] = {
        "passed": bool,            # True only when every gated check passed
        "reasons": [str, ...],     # one line per failed check, in operator terms
        "checks": {name: bool},    # every gated check by name, e.g. "sanity:battery_full_not_charge"
    }

``report["format"]`` is :data:`REPORT_FORMAT`. :func:`read_gate` loads the gate from a validate
output dir for the bundle stage.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from pathlib import Path
from typing import Any

from pipeline.explain.grid import markdown_section
from schemas.errors import StageError

REPORT_FORMAT = "cubesat-rl-validation/1"
REPORT_JSON = "report.json"
REPORT_MD = "report.md"


def _pct(x: float) -> str:
    return f"{100.0 * x:.0f} %"


def gate(
    report: dict[str, Any], survival_margin: float, survival_gated: Iterable[str] | None = None
) -> dict[str, Any]:
    """Decide the gate from a report's checks; returns ``{"passed", "reasons", "checks"}``.

    Gated: every sanity case, every monotone check, responsiveness of every grid, the
    randomised-weights comparison (when the policy has weights), numpy-vs-torch parity (when a
    bundle was compared), and survival against the rule-based policy on every flight in
    ``survival_gated`` (None: on every flight flown; ``validate.survival_vs_rule``).
    """
    gated_flights = None if survival_gated is None else set(survival_gated)
    checks: dict[str, bool] = {}
    reasons: list[str] = []
    for case in report.get("sanity_cases", []):
        checks[f"sanity:{case['name']}"] = case["passed"]
        if not case["passed"]:
            verb = "choose" if case["mode"] == "expect" else "avoid"
            reasons.append(
                f"sanity case {case['name']}: the policy must {verb} {case['action']} with "
                f"probability >= {case['min_probability']:.2f} in {_pct(case['min_pass_rate'])} "
                f"of states, but did so in {_pct(case['pass_rate'])} "
                f"(mean p({case['action']}) = {case['mean_probability']:.2f})"
            )
    for check in report.get("monotone", []):
        checks[f"monotone:{check['name']}"] = check["passed"]
        if not check["passed"]:
            direction = "rises" if check["toward"] == "high" else "falls"
            reasons.append(
                f"monotone response {check['name']}: p({check['action']}) must rise by "
                f">= {check['margin']:.2f} as {check['sweep']} {direction}, "
                f"but rose by {check['rise']:.2f}"
            )
    for item in report.get("responsiveness", []):
        checks[f"responsiveness:{item['grid']}"] = item["passed"]
        if not item["passed"]:
            reasons.append(
                f"responsiveness {item['grid']}: the chosen action differs from "
                f"{item['modal_action']} in {_pct(item['action_change'])} of cells, needs "
                f">= {_pct(item['min_action_change'])} (an unresponsive policy)"
            )
    for item in report.get("randomized", {}).get("grids", []):
        checks[f"randomized:{item['grid']}"] = item["passed"]
        if not item["passed"]:
            reasons.append(
                f"randomised weights {item['grid']}: the map differs from a randomly initialised "
                f"network by only {item['mean_total_variation']:.3f} (total variation), needs "
                f">= {item['min_difference']:.3f}; the plot does not reflect learning"
            )
    par = report.get("parity")
    if par and "max_abs_difference" in par:
        checks["parity"] = par["passed"]
        if not par["passed"]:
            reasons.append(
                f"export parity: the bundle's numpy policy differs from the training policy by "
                f"up to {par['max_abs_difference']:.3g} in probability (tolerance "
                f"{par['tolerance']:.3g}); the export or the feature order is broken"
            )
    for engine, surv in report.get("survival", {}).items():
        policies = surv.get("policies", {})
        if "agent" not in policies or "rule_based" not in policies:
            continue
        if gated_flights is not None and engine not in gated_flights:
            continue
        agent, rule = policies["agent"], policies["rule_based"]
        ok = agent["survival_rate"] >= rule["survival_rate"] - survival_margin
        checks[f"survival:{engine}"] = ok
        if not ok:
            reasons.append(
                f"survival ({engine}): the agent survived {_pct(agent['survival_rate'])} of "
                f"{surv['episodes']} episodes, the rule-based policy {_pct(rule['survival_rate'])}"
                + (f" (margin {_pct(survival_margin)})" if survival_margin else "")
            )
    return {"passed": bool(checks) and all(checks.values()), "reasons": reasons, "checks": checks}


def robustness(report: dict[str, Any], survival_gated: Iterable[str] | None = None) -> dict:
    """The robustness table: per flight (engine, or the randomised twin), the agent's and the
    rule-based policy's survival, failures by cause and action shares, and whether the gate
    holds the agent to the rule there.

    Returns ``{"rows": [{"flight", "engine", "fidelity", "uncertainty", "episodes",
    "duration_s", "gated", "agent_minus_rule", "policies": {name: {...}}}], "skipped":
    {flight: reason}}``.
    """
    gated_flights = None if survival_gated is None else set(survival_gated)
    rows: list[dict[str, Any]] = []
    skipped: dict[str, str] = {}
    for flight, surv in report.get("survival", {}).items():
        if "skipped" in surv:
            skipped[flight] = surv["skipped"]
            continue
        pol = surv.get("policies", {})
        eng = surv.get("engine", {})
        row = {
            "flight": flight,
            "engine": eng.get("engine", flight),
            "fidelity": eng.get("fidelity"),
            "uncertainty": bool(eng.get("uncertainty", False)),
            "episodes": surv["episodes"],
            "duration_s": surv["duration_s"],
            "gated": gated_flights is None or flight in gated_flights,
            "agent_minus_rule": (
                pol["agent"]["survival_rate"] - pol["rule_based"]["survival_rate"]
                if "agent" in pol and "rule_based" in pol else None
            ),
            "policies": {
                name: {k: p.get(k) for k in
                       ("survival_rate", "mean_time_alive_s", "failures", "action_shares")}
                for name, p in pol.items()
            },
        }
        rows.append(row)
    return {"rows": rows, "skipped": skipped}


def _shares(shares: dict[str, float] | None) -> str:
    if not shares:
        return "n/a"
    return " / ".join(f"{a} {v:.2f}" for a, v in shares.items())


def _failures(failures: dict[str, int] | None) -> str:
    if not failures:
        return "none"
    return ", ".join(f"{k} {v}" for k, v in sorted(failures.items()))


def robustness_markdown(rob: dict[str, Any]) -> list[str]:
    """The robustness section of report.md (one row per flight and policy)."""
    if not rob or (not rob.get("rows") and not rob.get("skipped")):
        return []
    lines = ["## Robustness: every engine, and the randomised twin", ""]
    lines += _table(
        ["flight", "episodes x days", "policy", "survival", "mean days alive",
         "failures by cause", "action shares (decisions alive)", "gated"],
        [
            [
                f"`{r['flight']}`" if j == 0 else "",
                f"{r['episodes']} x {r['duration_s'] / 86400.0:.1f}" if j == 0 else "",
                name,
                _pct(p["survival_rate"]),
                f"{p['mean_time_alive_s'] / 86400.0:.1f}",
                _failures(p["failures"]),
                _shares(p["action_shares"]),
                ("yes" if r["gated"] else "no (reported)") if name == "agent" else "",
            ]
            for r in rob["rows"]
            for j, (name, p) in enumerate(r["policies"].items())
        ],
    )
    lines.append("")
    lines.append(
        "Each engine flies the nominal mission; `randomised` is native fast with every episode "
        "drawing the mission's `uncertainty:`. Every flight flies the same seeds. Gated: the "
        "agent must survive at least as often as the rule-based policy there."
    )
    for flight, why in rob.get("skipped", {}).items():
        lines.append(f"- `{flight}`: skipped ({why})")
    lines.append("")
    return lines


def write_json(out_dir: Path, report: dict[str, Any]) -> Path:
    path = out_dir / REPORT_JSON
    path.write_text(json.dumps(report, indent=2, sort_keys=False) + "\n", encoding="utf-8")
    return path


def read_gate(validate_dir: str | Path) -> dict[str, Any]:
    """The gate of a finished validate stage (for the bundle stage).

    Raises:
        StageError: no report, unreadable JSON, or a report without a gate.
    """
    path = Path(validate_dir) / REPORT_JSON
    try:
        report = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise StageError(f"{path}: missing; run the validate stage first") from exc
    except json.JSONDecodeError as exc:
        raise StageError(f"{path}: not valid JSON: {exc}") from exc
    g = report.get("gate")
    if report.get("format") != REPORT_FORMAT or not isinstance(g, dict) or "passed" not in g:
        raise StageError(
            f"{path}: format: expected a {REPORT_FORMAT!r} report with a gate, "
            f"got format {report.get('format')!r}"
        )
    return g


def _table(header: list[str], rows: list[list[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return lines


def markdown(report: dict[str, Any]) -> str:
    """The human-readable report (plots linked as images beside it)."""
    g = report["gate"]
    lines = [
        f"# Validation report: {report['mission']}",
        "",
        f"Policy: `{report.get('policy') or '(in-memory policy)'}`",
        "",
    ]
    ag = report.get("against")
    if ag:
        lines += [
            f"An agent trained on mission `{ag['trained_on']}` flown on `{ag['flown_on']}`'s "
            "twin, observation and actions mapped by name. Observed although "
            f"`{ag['flown_on']}`'s file does not: {ag['observation_added'] or 'nothing'}; "
            f"scaled as on `{ag['trained_on']}`: {ag['observation_rescaled'] or 'nothing'}; "
            f"actions it never chooses: {ag['actions_unused'] or 'none'}.",
            "",
        ]
    lines += [
        f"**Gate: {'PASSED' if g['passed'] else 'FAILED'}**"
        + ("" if g["passed"] else " (the bundle stage refuses this policy unless `--force`)"),
        "",
    ]
    lines += [f"- {r}" for r in g["reasons"]]
    lines += ["", "## Input-space plots", ""]
    bg = report.get("backgrounds", {})
    if bg:
        lines.append(
            f"Every other input comes from {bg.get('states', '?')} background states of "
            f"{bg.get('episodes', '?')} nominal twin rollouts (rule-based policy), "
            f"{_pct(bg.get('eclipse_fraction', 0.0))} of them in eclipse."
        )
        lines.append("")
    for name, figs in report.get("figures", {}).items():
        lines.append(f"### {name}")
        lines.append("")
        for kind, rel in figs.items():
            lines.append(f"![{name} {kind}]({rel})")
        lines.append("")
    lines += ["## Sanity cases", ""]
    lines += _table(
        ["case", "rule", "lighting", "pass rate", "needed", "mean p", "result",
         "rule-based policy's pass rate"],
        [
            [
                c["name"],
                f"{'p' if c['mode'] == 'expect' else '1 - p'}({c['action']}) >= "
                f"{c['min_probability']:.2f}",
                c["lighting"],
                _pct(c["pass_rate"]),
                _pct(c["min_pass_rate"]),
                f"{c['mean_probability']:.2f}",
                "pass" if c["passed"] else "**FAIL**",
                "n/a" if c.get("rule_based_pass_rate") is None else _pct(c["rule_based_pass_rate"]),
            ]
            for c in report.get("sanity_cases", [])
        ],
    )
    lines += [
        "",
        "The last column is the mission's rule-based policy on the same states (its mode reset, "
        "so no hysteresis): a case it fails asks for more than the operator's own rule does. It "
        "is context, not gated.",
    ]
    lines += ["", "## Responsiveness", ""]
    lines += _table(
        ["grid", "most common action", "cells with another action", "needed", "spread (TV)",
         "result"],
        [
            [
                r["grid"],
                r["modal_action"],
                _pct(r["action_change"]),
                _pct(r["min_action_change"]),
                f"{r['probability_spread']:.3f}",
                "pass" if r["passed"] else "**FAIL**",
            ]
            for r in report.get("responsiveness", [])
        ],
    )
    lines += ["", "Monotone response:", ""]
    lines += _table(
        ["check", "p of", "swept", "rise", "margin", "largest step back", "result"],
        [
            [
                m["name"],
                m["action"],
                f"{m['sweep']} toward {m['toward']}",
                f"{m['rise']:.2f}",
                f"{m['margin']:.2f}",
                f"{m['largest_drop']:.2f}",
                "pass" if m["passed"] else "**FAIL**",
            ]
            for m in report.get("monotone", [])
        ],
    )
    rnd = report.get("randomized", {})
    lines += ["", "Randomised-weights comparison:", ""]
    if rnd.get("grids"):
        lines += _table(
            ["grid", "mean TV vs random net", "argmax disagreement", "needed", "result"],
            [
                [
                    r["grid"],
                    f"{r['mean_total_variation']:.3f}",
                    _pct(r["argmax_disagreement"]),
                    f"{r['min_difference']:.3f}",
                    "pass" if r["passed"] else "**FAIL**",
                ]
                for r in rnd["grids"]
            ],
        )
    else:
        lines.append(f"not applicable: {rnd.get('skipped', 'no weights')}")
    par = report.get("parity") or {}
    lines += ["", "## Export parity (numpy bundle vs torch)", ""]
    if "max_abs_difference" in par:
        lines.append(
            f"Largest probability difference over {par['states']} states: "
            f"{par['max_abs_difference']:.3g} (tolerance {par['tolerance']:.3g}): "
            f"{'pass' if par['passed'] else '**FAIL**'}"
        )
    else:
        lines.append(par.get("skipped", "no bundle compared"))
    lines += ["", *markdown_section(report)]
    lines += ["", "## Survival against baselines", ""]
    for engine, surv in report.get("survival", {}).items():
        if "skipped" in surv:
            lines += [f"Flight `{engine}`: skipped ({surv['skipped']}).", ""]
            continue
        lines.append(
            f"Engine `{engine}`: {surv['episodes']} seeded episodes of "
            f"{surv['duration_s'] / 86400.0:.1f} days (seeds {surv['seeds'][0]}..."
            f"{surv['seeds'][-1]}), the same for every policy."
        )
        lines.append("")
        kinds = sorted({k for p in surv["policies"].values() for k in p["failures"]})
        lines += _table(
            ["policy", "survival rate", "mean time alive [day]", *[f"failed: {k}" for k in kinds]],
            [
                [
                    name,
                    _pct(p["survival_rate"]),
                    f"{p['mean_time_alive_s'] / 86400.0:.1f}",
                    *[str(p["failures"].get(k, 0)) for k in kinds],
                ]
                for name, p in surv["policies"].items()
            ],
        )
        lines.append("")
    lines += robustness_markdown(report.get("robustness", {}))
    return "\n".join(lines) + "\n"


def write_markdown(out_dir: Path, report: dict[str, Any]) -> Path:
    path = out_dir / REPORT_MD
    path.write_text(markdown(report), encoding="utf-8")
    return path
