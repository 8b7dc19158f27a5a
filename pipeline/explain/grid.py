"""The recommendation attribution aggregated over a validation grid (the validate report's
"Attribution" table and ``<grid>_attribution.png``).

Each grid cell's states (the cell's feature values over a few background states) are explained
against the healthy baseline exactly as the console explains one recommendation: integrated
gradients of the most probable action's probability, summed per operator feature. The report
gives, per action, the mean attribution of each feature over the states where that action is
the most probable one: what drives the agent to that action across the grid.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.explain.attribution import ProbsFn, complete_gradients, group_sums
from pipeline.explain.baseline import HealthyBaseline
from pipeline.explain.groups import feature_groups
from schemas.specs import ObservationSpec

#: Quadratures for the grid (many states: a coarser start than for one recommendation).
GRID_REFINE = ((1, 12), (8, 12), (32, 12), (128, 8))


def grid_attribution(
    probs_fn: ProbsFn,
    spec: ObservationSpec,
    action_names: Sequence[str],
    obs: np.ndarray,
    *,
    grid: str,
    wheel_names: Sequence[str] = (),
    baseline: HealthyBaseline | None = None,
    refine: tuple[tuple[int, int], ...] = GRID_REFINE,
) -> dict[str, Any]:
    """Attribution of every state's most probable action, aggregated per action.

    Args:
        probs_fn: The policy.
        spec: Its observation spec.
        action_names: Its actions.
        obs: The grid's normalised states ``[N, d]``.
        grid: The grid's name.
        wheel_names: Wheel names for the labels.
        baseline: The healthy baseline (default :class:`HealthyBaseline`).
        refine: The quadratures tried per state until its attribution is complete.

    Returns:
        ``{"grid", "states", "baseline", "features": [label], "by_action": {action: {"states",
        "mean": [per feature], "mean_change"}}, "max_completeness_gap"}``.
    """
    base = baseline or HealthyBaseline()
    obs = np.asarray(obs, dtype=np.float64)
    b = base.state(spec, obs)
    attr, _ = complete_gradients(probs_fn, obs, b, refine=refine)  # [N, A, d]
    p_x = np.asarray(probs_fn(obs), dtype=np.float64)
    p_b = np.asarray(probs_fn(b), dtype=np.float64)
    chosen = np.argmax(p_x, axis=1)
    rows = np.arange(len(obs))
    own = attr[rows, chosen]  # [N, d]
    groups = feature_groups(spec, wheel_names)
    sums = group_sums(own, groups)  # [N, G]
    change = p_x[rows, chosen] - p_b[rows, chosen]
    gap = np.abs(change - own.sum(axis=1))
    by_action: dict[str, Any] = {}
    for a, name in enumerate(action_names):
        mask = chosen == a
        if not np.any(mask):
            continue
        by_action[name] = {
            "states": int(mask.sum()),
            "mean": np.round(sums[mask].mean(axis=0), 5).tolist(),
            "mean_change": round(float(change[mask].mean()), 5),
        }
    return {
        "grid": grid,
        "states": int(len(obs)),
        "baseline": base.model_dump(),
        "features": [g.label for g in groups],
        "by_action": by_action,
        "max_completeness_gap": float(gap.max()) if len(gap) else 0.0,
    }


def render(result: dict[str, Any], path: Path, mission: str) -> Path:
    """A bar chart per action: mean attribution of each operator feature (PNG)."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    actions = list(result["by_action"])
    features = result["features"]
    fig, axes = plt.subplots(1, max(1, len(actions)), figsize=(3.2 * max(1, len(actions)), 3.6),
                             dpi=80, sharey=True, squeeze=False)
    y = np.arange(len(features))
    for ax, name in zip(axes[0], actions, strict=False):
        item = result["by_action"][name]
        v = np.array(item["mean"])
        ax.barh(y, v, color=np.where(v >= 0, "#2a7", "#c44"))
        ax.axvline(0.0, color="black", linewidth=0.8)
        ax.set_title(f"{name} ({item['states']} states)", fontsize=9)
        ax.set_xlabel(f"mean attribution to p({name})", fontsize=8)
        ax.tick_params(labelsize=8)
    axes[0][0].set_yticks(y, features)
    fig.suptitle(f"{mission}: what moves each recommendation (grid {result['grid']}, "
                 "integrated gradients from the healthy baseline)", fontsize=9)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png")
    plt.close(fig)
    return path


def markdown_section(report: dict[str, Any]) -> list[str]:
    """The validate report's "Attribution" section (empty when the report has none)."""
    items = report.get("attribution") or []
    if not items:
        return []
    b = items[0]["baseline"]
    lines = [
        "## Attribution",
        "",
        "Integrated gradients of the most probable action's probability, from the healthy "
        f"baseline (battery {100 * b['battery_charge']:.0f} %, wheels "
        f"{100 * b['wheel_saturation']:.0f} %, body rate {b['body_rate_rad_s']:g} rad/s, umbra; "
        "attitude and orbit held), summed per operator feature and averaged over the grid's "
        "states where the action is the most probable. Positive pushes toward the action.",
        "",
    ]
    for item in items:
        header = ["action", "states", "p change", *item["features"]]
        lines.append(f"Grid `{item['grid']}` ({item['states']} states, largest completeness "
                     f"gap {item['max_completeness_gap']:.2g}):")
        lines.append("")
        lines.append("| " + " | ".join(header) + " |")
        lines.append("|" + "---|" * len(header))
        for name, a in item["by_action"].items():
            cells = [name, str(a["states"]), f"{a['mean_change']:+.2f}",
                     *[f"{v:+.2f}" for v in a["mean"]]]
            lines.append("| " + " | ".join(cells) + " |")
        if item.get("figure"):
            lines += ["", f"![{item['grid']} attribution]({item['figure']})"]
        lines.append("")
    return lines
