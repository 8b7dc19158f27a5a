"""How long the validate stage takes on lime, part by part, with its default settings.

    .venv/bin/python benchmarks/validate.py [TRAIN_DIR]

With a train stage output dir the trained torch policy is validated; without one, a
hand-written threshold policy over the same observation stands in (the cost of the stage is
the twin, not the network). Prints wall times of backgrounds, grids + plots, checks, survival
and the whole stage, and the number of twin steps simulated.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def threshold_policy(spec):
    """Drift when healthy, charge below 30 % battery, desaturate above 70 % wheel speed."""
    b = spec.index("battery_charge_fraction")
    sl = spec.feature_slice("wheel_speed_fraction")

    def probs(obs):
        obs = np.asarray(obs, dtype=np.float64)
        w = np.abs(obs[:, sl]).max(axis=1)
        z = np.stack([np.zeros(len(obs)), 12 * (0.3 - obs[:, b]), 12 * (w - 0.7)], axis=1)
        e = np.exp(z - z.max(axis=1, keepdims=True))
        return e / e.sum(axis=1, keepdims=True)

    return probs


def main() -> None:
    from pipeline.progress import NullProgress
    from pipeline.stages.validate import validate_policy
    from pipeline.validation.backgrounds import collect_backgrounds
    from schemas.loader import load_mission

    mission = load_mission(ROOT / "missions" / "lime.yaml")
    settings = mission.validate_settings
    if len(sys.argv) > 1:
        from pipeline.training.trained import load_trained

        policy = load_trained(sys.argv[1])
        label = f"trained policy {policy.path}"
    else:
        policy = threshold_policy(mission.observation_spec)
        label = "hand-written threshold policy"
    t0 = time.perf_counter()
    bg = collect_backgrounds(mission, settings)
    t_bg = time.perf_counter() - t0
    progress = NullProgress()
    with tempfile.TemporaryDirectory() as tmp:
        t1 = time.perf_counter()
        out = validate_policy(mission, policy, Path(tmp), backgrounds=bg, progress=progress)
        t_rest = time.perf_counter() - t1
    steps = int(settings.survival_duration or mission.episode.duration) // int(
        mission.episode.decision_interval
    )
    copies = settings.survival_episodes * (2 + len(mission.actions))
    print(f"validate stage on lime ({label})")
    print(f"  backgrounds: {len(bg)} states from {settings.background_episodes} rollouts: "
          f"{t_bg:.1f} s")
    for line in progress.lines:
        print(f"  {line}")
    print(f"  survival: {copies} copies x {steps} decision steps = {copies * steps} twin steps")
    print(f"  checks + survival + report: {t_rest:.1f} s; whole stage: {t_bg + t_rest:.1f} s")
    print(f"  gate passed: {out['gate']['passed']}")
    for reason in out["gate"]["reasons"]:
        print(f"    - {reason}")
    for name, p in out["survival"]["native"]["policies"].items():
        print(f"  {name}: survival {p['survival_rate']:.0%}, "
              f"{p['mean_time_alive_s'] / 86400:.1f} days alive, failures {p['failures']}")


if __name__ == "__main__":
    main()
