"""The corner the validate stage's "wheels high" case samples: every wheel high, in eclipse.

    .venv/bin/python benchmarks/corner_probe.py MISSION [--clone] [--policy ZIP]... [OVERRIDE]...

Scores policies on the ``wheels_high_desaturate`` case's states split by lighting: the share
of states whose desaturate probability reaches the case's ``min_probability``, with every
wheel at 90 % (battery 50-100 %) and over the case's whole region. ``--clone`` clones the
mission's warm-start teacher into a fresh actor (the train stage's checkpoint 0, seed 0) and
scores it; ``--policy`` scores a saved checkpoint (e.g. a run's
``train/checkpoints/seed-0/ckpt-000000000.zip``, the clone, and ``validate/chosen/policy.zip``).
The mission's rule-based policy is scored on the same states for reference.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

CASE = "wheels_high_desaturate"
PROBE_SATURATION = 0.9
STATES = 4000


def clone_probs(mission):
    """The warm start's clone (seed 0) as a probs function, and its summary."""
    import torch

    from pipeline.training.evaluation import twin_vec_env
    from pipeline.training.learner import learner_env, new_model
    from pipeline.training.starts import training_mission
    from pipeline.training.warm_start import warm_start

    t = mission.train
    torch.set_num_threads(t.torch_threads)
    vec = learner_env(twin_vec_env, training_mission(mission), t.n_envs, 0, t.episode_duration)
    model = new_model(t, vec, 0, None)
    summary = warm_start(model, mission, 0)

    def probs(obs):
        with torch.no_grad():
            dist = model.policy.get_distribution(torch.as_tensor(obs, dtype=torch.float32))
            return dist.distribution.probs.numpy().astype(np.float64)

    return probs, summary


def main() -> None:
    from pipeline.training.trained import load_trained
    from pipeline.validation.backgrounds import collect_backgrounds
    from pipeline.validation.checks import rule_based_probs
    from pipeline.validation.sampling import InputSpace, as_probs_fn, evaluate_probs, resolve_action
    from schemas.loader import load_mission
    from schemas.validate_settings import Span

    args = sys.argv[1:]
    if not args:
        sys.exit(__doc__)
    path, rest = args[0], args[1:]
    clone, zips, overrides = False, [], []
    while rest:
        a = rest.pop(0)
        if a == "--clone":
            clone = True
        elif a == "--policy":
            zips.append(rest.pop(0))
        else:
            overrides.append(a)
    mission = load_mission(path, overrides)
    settings = mission.validate_settings
    case = next(c for c in settings.sanity_cases if c.name == CASE)
    names = [a.name for a in mission.actions]
    kinds = [a.kind for a in mission.actions]
    act = resolve_action(case.expect, names, kinds, CASE)
    space = InputSpace(mission.observation_spec, [w.name for w in mission.reaction_wheels])
    t0 = time.perf_counter()
    bg = collect_backgrounds(mission, settings)
    print(f"{mission.name}: {len(bg)} background states ({time.perf_counter() - t0:.0f} s); "
          f"case {CASE}: {dict((k, (v.low, v.high)) for k, v in case.region.items())}, "
          f"p >= {case.min_probability:g}")
    policies: list[tuple[str, object]] = [("rule", rule_based_probs(mission))]
    if clone:
        t1 = time.perf_counter()
        probs, summary = clone_probs(mission)
        print(f"clone: {summary['states']} states, agreement {summary['held_out_agreement']:.1%}, "
              f"collect {summary['collect_s']:.0f} s + fit {summary['fit_s']:.0f} s "
              f"({time.perf_counter() - t1:.0f} s)")
        policies.append(("clone", probs))
    for z in zips:
        policies.append((z, as_probs_fn(load_trained(z))))
    rng = np.random.default_rng(0)
    probes = {}
    for lighting in ("sunlit", "eclipse"):
        base = bg.select(lighting).draw(STATES, rng)
        at90 = space.apply_region(base.copy(), {
            "wheel_saturation": Span(low=PROBE_SATURATION, high=PROBE_SATURATION),
            "battery_charge": Span(low=0.5, high=1.0)}, rng, CASE)
        region = space.apply_region(base.copy(), case.region, rng, CASE)
        probes[lighting] = (at90, region)
    print(f"{'policy':<58} {'sunlit@90':>10} {'eclipse@90':>11} {'sunlit':>8} {'eclipse':>8}")
    for label, probs in policies:
        cells = []
        for lighting in ("sunlit", "eclipse"):
            for obs in probes[lighting]:
                p = evaluate_probs(probs, obs, len(names))[:, act]
                cells.append(float(np.mean(p >= case.min_probability)))
        s90, s_all, e90, e_all = cells
        print(f"{label[-58:]:<58} {s90:>10.1%} {e90:>11.1%} {s_all:>8.1%} {e_all:>8.1%}")


if __name__ == "__main__":
    main()
