"""The three renderings of a sampled grid, as PNGs with titles and axes in operator terms.

1. ``<grid>_sampled.png``: one action sampled from the stochastic policy per cell.
2. ``<grid>_argmax.png``: the most probable action per cell.
3. ``<grid>_blend.png``: each action has a primary colour; each cell mixes the colours in
   proportion to the action probabilities (mean over the backgrounds), with a legend.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from pipeline.validation.sampling import GridResult

#: Primary colours by action kind; further actions take the secondary colours.
KIND_COLOURS = {
    "drift": (0.0, 0.0, 1.0),
    "charge": (0.0, 0.8, 0.0),
    "desaturate": (1.0, 0.0, 0.0),
}
EXTRA_COLOURS = ((1.0, 0.85, 0.0), (1.0, 0.0, 1.0), (0.0, 0.9, 0.9), (0.5, 0.5, 0.5))


def action_colours(kinds: Sequence[str]) -> np.ndarray:
    """One RGB colour per action ``[n_actions, 3]``: by kind, the rest from a fixed list."""
    out, extra, used = [], iter(EXTRA_COLOURS), set()
    for kind in kinds:
        colour = KIND_COLOURS.get(kind)
        if colour is None or colour in used:
            colour = next(extra, (0.3, 0.3, 0.3))
        used.add(colour)
        out.append(colour)
    return np.array(out, dtype=np.float64)


def axis_label(feature: str) -> str:
    """An operator's axis label, with its unit."""
    if feature == "wheel_saturation":
        return "Wheel saturation: largest |wheel speed| / max safe speed [%]"
    if feature.startswith("wheel_saturation["):
        wheel = feature[len("wheel_saturation[") : -1]
        return f"Wheel {wheel} saturation: |speed| / max safe speed [%]"
    if feature == "battery_charge":
        return "Battery charge [%]"
    return feature


RENDERINGS = {
    "sampled": "action sampled from the stochastic policy",
    "argmax": "most probable action (argmax)",
    "blend": "action probabilities blended (primary colour per action)",
}


def render(
    result: GridResult,
    kind: str,
    action_names: Sequence[str],
    action_kinds: Sequence[str],
    path: Path,
    mission: str,
    label: str = "",
) -> Path:
    """Write one rendering of a grid to ``path`` (PNG) and return the path."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    colours = action_colours(action_kinds)
    if kind == "sampled":
        image = colours[result.sampled]
    elif kind == "argmax":
        image = colours[result.argmax]
    elif kind == "blend":
        image = np.clip(result.probs @ colours, 0.0, 1.0)
    else:
        raise ValueError(f"unknown rendering {kind!r}; known: {list(RENDERINGS)}")
    xs, ys = result.x * 100.0, result.y * 100.0
    dx = (xs[-1] - xs[0]) / max(1, len(xs) - 1)
    dy = (ys[-1] - ys[0]) / max(1, len(ys) - 1)
    extent = (xs[0] - dx / 2, xs[-1] + dx / 2, ys[0] - dy / 2, ys[-1] + dy / 2)
    fig, ax = plt.subplots(figsize=(7.2, 5.4), dpi=80)
    ax.imshow(image, origin="lower", extent=extent, aspect="auto", interpolation="nearest")
    ax.set_xlabel(axis_label(result.grid.x.feature))
    ax.set_ylabel(axis_label(result.grid.y.feature))
    lighting = "" if result.grid.lighting == "any" else f", {result.grid.lighting} only"
    ax.set_title(
        f"{mission}{label}\n{RENDERINGS[kind]}\n"
        f"mean over {result.n_backgrounds} background states from nominal rollouts{lighting}",
        fontsize=9,
    )
    handles = [
        Patch(facecolor=colours[i], edgecolor="black", label=name)
        for i, name in enumerate(action_names)
    ]
    legend_title = "colour mix = probabilities" if kind == "blend" else "action"
    ax.legend(
        handles=handles,
        title=legend_title,
        loc="upper left",
        bbox_to_anchor=(1.01, 1.0),
        fontsize=8,
        title_fontsize=8,
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png")
    plt.close(fig)
    return path


def render_all(
    result: GridResult,
    action_names: Sequence[str],
    action_kinds: Sequence[str],
    out_dir: Path,
    mission: str,
    suffix: str = "",
    label: str = "",
    kinds: Sequence[str] = tuple(RENDERINGS),
) -> dict[str, Path]:
    """Write the renderings of one grid; returns ``{rendering: path}``."""
    return {
        kind: render(
            result,
            kind,
            action_names,
            action_kinds,
            out_dir / f"{result.grid.name}_{kind}{suffix}.png",
            mission,
            label,
        )
        for kind in kinds
    }
