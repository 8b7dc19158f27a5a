"""The battery voltage a mission's twin writes as telemetry, against its charger's limit.

    .venv/bin/python benchmarks/battery_taper.py [--missions lime,twou] [--seeds 0,1] [--days 1]

For each mission with a ``battery_voltage`` column: the lowest and highest value of that column
over ``pipeline check``'s range rollout (a day of random actions, :func:`pipeline.story.
range_warnings`, with the column's range opened so every value is reported), per seed, next to
the CC-CV limit (``battery.charge_voltage``, default the OCV curve's top) and the declared
``valid_range``. The twin's charger holds the voltage at or below the limit.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--missions", default="lime,twou")
    parser.add_argument("--seeds", default="0,1")
    parser.add_argument("--days", type=float, default=1.0)
    args = parser.parse_args()

    from pipeline.story import range_warnings
    from schemas.loader import load_mission

    print("| mission | column | seed | produced | charge voltage | declared valid_range |")
    print("|---|---|---|---|---|---|")
    for name in args.missions.split(","):
        path = ROOT / "missions" / f"{name}.yaml"
        mission = load_mission(path)
        columns = [c for c, s in mission.telemetry.columns.items()
                   if s.feeds.strip() == "battery_voltage"]
        if not columns:
            print(f"| {name} | (no battery_voltage column) | | | | |")
            continue
        column = columns[0]
        spec = mission.telemetry.columns[column]
        opened = load_mission(path, [f"telemetry.columns.{column}.valid_range=[0,1]"])
        for seed in (int(s) for s in args.seeds.split(",")):
            (w,) = [w for w in range_warnings(opened, seed=seed, days=args.days)
                    if w.column == column]
            print(f"| {name} | {column} | {seed} | {w.produced[0]:.4g} .. {w.produced[1]:.4g} "
                  f"{w.unit} | {mission.battery.charge_voltage_V:.3f} V | "
                  f"{list(spec.valid_range) if spec.valid_range else '-'} {w.unit} |")


if __name__ == "__main__":
    main()
