"""Generic vs tailored: every agent flown on every mission's twin where it maps by name.

    .venv/bin/python benchmarks/generic_vs_tailored.py --agent lime=tests/data/lime_agent \\
        --agent twou=RUN_DIR/train --agent sixu=RUN_DIR/train [--days 30] [--episodes 10]
        [--engine native_fast] [--missions lime sixu twou]

Rows: the mission an agent was trained on; columns: the mission whose twin it flies
(:func:`pipeline.validation.against.map_onto`: observation features by name with the agent's
scales, actions by name and kind; anything else is refused and the cell says why). Each cell is
the survival flight of the validate stage (the agent and the rule-based policy on the same
seeded episodes; the rule reads the true state, so a column's rule figure is the same in every
row): agent survival, rule survival, the agent's mean days alive and its action shares. The
agent flies as its numpy actor (the flight bundle's arithmetic). Prints the matrix as markdown.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _agent(path: str):
    from pipeline.training.trained import load_trained

    p = Path(path)
    if (p / "train").is_dir():
        p = p / "train"
    trained = load_trained(p)

    class _Numpy:  # the trained policy's specs, the numpy actor's probabilities
        obs_spec = trained.obs_spec
        action_names = trained.action_names
        probs = staticmethod(trained.numpy_mlp().probs)

    return _Numpy(), trained


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--agent", action="append", default=[], metavar="MISSION=PATH",
                    help="an agent and the mission it was trained on (repeat)")
    ap.add_argument("--missions", nargs="*", default=["lime", "sixu", "twou"])
    ap.add_argument("--days", type=float, default=30.0)
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--engine", default="native_fast")
    args = ap.parse_args()

    from pipeline.validation.against import map_onto
    from pipeline.validation.survival import survival_comparison
    from schemas.errors import StageError
    from schemas.loader import load_mission

    agents = dict(a.split("=", 1) for a in args.agent) or {
        "lime": str(ROOT / "tests" / "data" / "lime_agent")}
    targets = {m: load_mission(ROOT / "missions" / f"{m}.yaml") for m in args.missions}
    cells: dict[tuple[str, str], str] = {}
    notes: list[str] = []
    for trained_on, path in agents.items():
        policy, trained = _agent(path)
        print(f"agent {trained.path} (trained on {trained_on})", flush=True)
        for flown_on, target in targets.items():
            try:
                mapped = map_onto(target, policy, trained_on=trained_on)
            except StageError as exc:
                reason = str(exc).split("does not map: ", 1)[-1]
                cells[trained_on, flown_on] = "does not map"
                notes.append(f"- {trained_on} on {flown_on}: does not map: {reason}")
                print(f"  {flown_on}: does not map: {reason}", flush=True)
                continue
            settings = mapped.mission.validate_settings.model_copy(update={
                "survival_episodes": args.episodes, "survival_duration": args.days * 86400.0,
                "engine_survival": {}})
            t0 = time.perf_counter()
            res = survival_comparison(mapped.mission, mapped.policy.probs, settings, args.engine)
            pol = res["policies"]
            a, r = pol["agent"], pol["rule_based"]
            shares = " / ".join(f"{k} {v:.2f}" for k, v in a["action_shares"].items() if v)
            fails = ", ".join(f"{k} {v}" for k, v in sorted(a["failures"].items())) or "none"
            cells[trained_on, flown_on] = (
                f"{a['survival_rate']:.0%} (rule {r['survival_rate']:.0%}), "
                f"{a['mean_time_alive_s'] / 86400:.1f} d"
            )
            notes.append(f"- {trained_on} on {flown_on}: agent failures {fails}; action shares "
                         f"{shares}; observed beyond {flown_on}'s file: "
                         f"{mapped.info['observation_added'] or 'nothing'}; rescaled: "
                         f"{mapped.info['observation_rescaled'] or 'nothing'}")
            print(f"  {flown_on}: {cells[trained_on, flown_on]} ({time.perf_counter() - t0:.0f} s)",
                  flush=True)
    print()
    print(f"{args.episodes} episodes x {args.days:g} days on {args.engine}; cell: agent survival "
          "(rule-based survival), agent mean days alive")
    print()
    print("| trained on \\ flown on | " + " | ".join(targets) + " |")
    print("|---|" + "---|" * len(targets))
    for trained_on in agents:
        print(f"| {trained_on} | " + " | ".join(cells.get((trained_on, m), "")
                                                for m in targets) + " |")
    print()
    print("\n".join(notes))


if __name__ == "__main__":
    main()
