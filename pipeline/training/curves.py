"""The learning curve of a training run: return and survival rate against timesteps (PNG)."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def learning_curve(metrics: list[dict], evals: list[dict], path: Path, title: str) -> None:
    """Plot training return and held-out survival rate / return against timesteps (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def num(rows: list[dict], key: str) -> np.ndarray:
        return np.array([float(r[key]) if r[key] not in ("", None) else np.nan for r in rows])

    fig, (ax_ret, ax_surv) = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True)
    for seed in sorted({int(r["seed"]) for r in metrics} | {int(r["seed"]) for r in evals}):
        m = [r for r in metrics if int(r["seed"]) == seed]
        e = [r for r in evals if int(r["seed"]) == seed]
        if m:
            ax_ret.plot(num(m, "timesteps"), num(m, "ep_return_mean"), lw=1, alpha=0.6,
                        label=f"seed {seed}: training episodes")
        if e:
            line = ax_ret.plot(num(e, "timesteps"), num(e, "mean_return"), "o-",
                               label=f"seed {seed}: held-out six-month episodes")
            ax_surv.plot(num(e, "timesteps"), num(e, "survival_rate"), "o-",
                         color=line[0].get_color(), label=f"seed {seed}")
        if m:
            ax_surv.plot(num(m, "timesteps"), num(m, "train_survival"), lw=1, alpha=0.4,
                         label=f"seed {seed}: training episodes")
    ax_ret.set_ylabel("mean episode return")
    ax_ret.legend(fontsize=7)
    ax_ret.grid(alpha=0.3)
    ax_surv.set_ylabel("survival rate")
    ax_surv.set_ylim(-0.05, 1.05)
    ax_surv.set_xlabel("timesteps")
    ax_surv.legend(fontsize=7)
    ax_surv.grid(alpha=0.3)
    fig.suptitle(f"{title}: PPO learning curve")
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)
