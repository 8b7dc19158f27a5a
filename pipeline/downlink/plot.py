"""A timeline of a decoded downlink for a person to look at: battery, wheels, chosen action.

Three panels (four when the mission declares housekeeping columns: their values by unit)
sharing the time axis (days since the first record): the battery (charge
fraction the policy saw, and the terminal voltage when downlinked), the wheel speeds (in the
telemetry's unit when downlinked, else as fractions of the limit), and the chosen action as
coloured bands with the refused cycles (no recommendation) marked. Columns are found by the
signal they carry (the sidecar's ``signal``), not by position.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np
import polars as pl

from schemas.errors import PacketError

_WHEEL = re.compile(r"^wheel_speed\[(\d+)\]$")


def _by_signal(columns: list[dict[str, Any]], table: pl.DataFrame) -> dict[str, str]:
    return {c["signal"]: c["name"] for c in columns if c.get("signal") and c["name"] in table.columns}


def _housekeeping(columns: list[dict[str, Any]], table: pl.DataFrame) -> dict[str, list[str]]:
    """The mission's housekeeping columns present in the table, grouped by unit."""
    out: dict[str, list[str]] = {}
    for c in columns:
        if c.get("signal") == "housekeeping" and c["name"] in table.columns:
            out.setdefault(c.get("unit", ""), []).append(c["name"])
    return out


def _draw_housekeeping(ax: Any, days: np.ndarray, table: pl.DataFrame,
                       groups: dict[str, list[str]]) -> None:
    """Housekeeping on one panel: the first unit on the left axis, a second on the right."""
    axes = [ax, ax.twinx()] if len(groups) > 1 else [ax]
    for axis, (unit, names) in zip(axes, list(groups.items())[:2], strict=False):
        for name in names:
            axis.plot(days, table[name].to_numpy(), lw=0.8, label=name.removeprefix("tlm."))
        axis.set_ylabel(f"housekeeping [{unit}]")
        axis.legend(loc="upper left" if axis is ax else "upper right", fontsize=8)


def plot_timeline(table: pl.DataFrame, columns: list[dict[str, Any]], out: Path,
                  title: str = "") -> Path:
    """Draw the timeline PNG of a decision table; returns ``out``.

    Raises:
        PacketError: the table has no rows or no ``time [s]`` column.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if table.height == 0 or "time [s]" not in table.columns:
        raise PacketError("downlink plot: no decision records with a time to plot "
                          "(decode the packets first, and check `pipeline downlink report`)")
    table = table.filter(pl.col("time [s]").is_not_null()).sort("time [s]")
    t0 = float(table["time [s]"][0])
    days = (table["time [s]"].to_numpy() - t0) / 86400.0
    signals = _by_signal(columns, table)
    housekeeping = _housekeeping(columns, table)
    rows = 4 if housekeeping else 3
    fig, axes = plt.subplots(rows, 1, sharex=True, figsize=(11, 7.5 + 2.0 * (rows - 3)),
                             gridspec_kw={"height_ratios": [2, 2, 2, 1][-rows:] if rows == 4 else [2, 2, 1]})
    ax_b, ax_w, ax_a = axes[0], axes[1], axes[-1]
    if housekeeping:
        _draw_housekeeping(axes[2], days, table, housekeeping)
    # battery
    charge = "obs.battery_charge_fraction [1]"
    if charge in table.columns:
        ax_b.plot(days, table[charge].to_numpy() * 100.0, color="tab:green", lw=1,
                  label="charge fraction (policy input)")
    ax_b.set_ylabel("battery charge [%]")
    volt = signals.get("battery_voltage")
    if volt is not None:
        ax_v = ax_b.twinx()
        ax_v.plot(days, table[volt].to_numpy(), color="tab:olive", lw=0.6, alpha=0.6,
                  label=volt.removeprefix("tlm."))
        ax_v.set_ylabel(volt.removeprefix("tlm."))
        ax_v.legend(loc="upper right", fontsize=8)
    ax_b.legend(loc="upper left", fontsize=8)
    # wheels
    wheels = sorted((int(m.group(1)), name) for s, name in signals.items() if (m := _WHEEL.match(s)))
    if wheels:
        for _i, name in wheels:
            ax_w.plot(days, table[name].to_numpy(), lw=0.8, label=name.removeprefix("tlm."))
        ax_w.set_ylabel(f"wheel speed [{wheels[0][1].rsplit('[', 1)[-1].rstrip(']')}]")
    else:
        fracs = sorted(c for c in table.columns if c.startswith("obs.wheel_speed_fraction"))
        for name in fracs:
            ax_w.plot(days, table[name].to_numpy(), lw=0.8, label=name.removeprefix("obs."))
        ax_w.set_ylabel("wheel speed / limit")
    ax_w.legend(loc="upper left", fontsize=8, ncol=3)
    ax_w.axhline(0.0, color="grey", lw=0.5)
    # action bands
    actions = [a for a in table["action"].unique(maintain_order=True).to_list() if a is not None]
    actions.sort()
    colours = plt.get_cmap("tab10")
    action = table["action"].to_list()
    edges = np.append(days, days[-1] + (days[-1] - days[-2] if len(days) > 1 else 1 / 288))
    for k, name in enumerate(actions):
        on = np.array([a == name for a in action])
        ax_a.fill_between(edges[:-1], k, k + 0.8, where=on, step="post", color=colours(k),
                          linewidth=0, label=name)
        share = on.mean() * 100.0
        ax_a.text(1.002, (k + 0.4) / (len(actions) + 1), f"{share:.0f}%", transform=ax_a.transAxes,
                  fontsize=8, va="center")
    refused = np.array([a is None for a in action])
    if refused.any():
        ax_a.plot(days[refused], np.full(refused.sum(), len(actions) + 0.4), "kx", ms=4,
                  label=f"refused ({refused.sum()})")
    ax_a.set_yticks([k + 0.4 for k in range(len(actions))], actions)
    ax_a.set_ylim(-0.2, len(actions) + 0.9)
    ax_a.set_xlabel("time since first record [day]")
    ax_a.set_ylabel("chosen action")
    if refused.any():
        ax_a.legend(loc="upper right", fontsize=8)
    fig.suptitle(title or f"downlink timeline: {table.height} decisions over {days[-1]:.1f} days")
    fig.tight_layout()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
