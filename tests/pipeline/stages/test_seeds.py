"""Several training seeds: the validate stage gates each and chooses by the gate, then survival."""

from __future__ import annotations

import json

import pytest

from pipeline.progress import NullProgress
from pipeline.runner import run_pipeline
from pipeline.stages.train import TrainStage
from pipeline.stages.validate import CHOSEN_DIR, SEEDS_DIR, ValidateStage, chosen_policy_dir
from pipeline.training.ranking import Standing, choose, rank_key, why_chosen
from pipeline.tune.trial import TrialResult
from pipeline.tune.trial import rank_key as trial_rank_key
from schemas.loader import load_mission
from tests.pipeline.stages.test_train import TINY
from tests.pipeline.tiny import NoTwin
from tests.pipeline.toy_env import toy_vec_env


def _s(passed, failed, agent, rule=0.9, ret=1.0):
    return Standing(gate_passed=passed, failed_checks=failed, checks=8, agent_survival=agent,
                    rule_survival=rule, mean_return=ret)


def test_the_gate_outranks_survival_and_survival_outranks_return():
    # the seeds 1 and 2: higher survival, one failed case; seed 0 passes
    seeds = {0: _s(True, 0, 0.95), 1: _s(False, 1, 1.0), 2: _s(False, 1, 1.0, ret=9.0)}
    assert choose(seeds) == 0
    assert why_chosen(0, seeds) == "seed 0 passes the gate, the next best does not"
    failing = {1: _s(False, 2, 1.0), 2: _s(False, 1, 0.5)}
    assert choose(failing) == 2
    assert "fewest gate checks (1 against 2)" in why_chosen(2, failing)
    margins = {0: _s(True, 0, 0.9, ret=5.0), 1: _s(True, 0, 1.0, ret=0.0)}
    assert choose(margins) == 1
    assert "larger survival margin over the rule (+10 % against +0 %)" in why_chosen(1, margins)
    returns = {0: _s(True, 0, 1.0, ret=0.5), 1: _s(True, 0, 1.0, ret=0.7)}
    assert choose(returns) == 1 and "higher mean return" in why_chosen(1, returns)
    assert choose({3: _s(True, 0, 1.0), 4: _s(True, 0, 1.0)}) == 3  # a tie: the first listed


def test_tune_ranks_its_trials_with_the_same_key():
    row = TrialResult(number=0, state="complete", values={}, gate_passed=False, failed_checks=2,
                      checks=8, agent_survival=0.8, rule_survival=0.9, mean_return=0.3)
    assert trial_rank_key(row) == rank_key(_s(False, 2, 0.8, 0.9, 0.3))
    pruned = TrialResult(number=1, state="pruned", values={}, gate_passed=True, failed_checks=0)
    assert trial_rank_key(pruned) < trial_rank_key(row)


def _quick(mission):
    from schemas.validate_settings import Grid, GridAxis

    small = Grid(x=GridAxis(feature="wheel_saturation", points=6),
                 y=GridAxis(feature="battery_charge", points=6))
    settings = mission.validate_settings.model_copy(update={
        "grids": (small,), "backgrounds_per_cell": 8, "survival_episodes": 2,
        "survival_duration": 3600.0, "background_episodes": 1, "background_duration": 6 * 3600.0,
    })
    return mission.model_copy(update={"validate_": settings})


@pytest.mark.slow
def test_two_seeds_are_gated_and_the_best_is_the_bundles_policy(lime_path, tmp_path):
    mission = _quick(load_mission(lime_path, [*TINY, "train.timesteps=256", "train.seeds=[0,1]"]))
    stages = [NoTwin(), TrainStage(env_factory=toy_vec_env), ValidateStage()]
    results = run_pipeline(mission, tmp_path, stages=stages, progress=NullProgress())
    validate = results[-1]
    out = validate.out_dir
    report = json.loads((out / "report.json").read_text())
    seeds = report["seeds"]
    assert [r["seed"] for r in seeds["rows"]] == [0, 1]
    # the choice is the ranking's best of what each seed's own report says
    standings = {}
    for r in seeds["rows"]:
        own = json.loads((out / SEEDS_DIR / f"seed-{r['seed']}" / "report.json").read_text())
        assert own["gate"]["passed"] == r["gate_passed"]
        assert sum(not ok for ok in own["gate"]["checks"].values()) == r["failed_checks"]
        assert r["failed"] == [k for k, ok in own["gate"]["checks"].items() if not ok]
        standings[r["seed"]] = Standing(
            gate_passed=r["gate_passed"], failed_checks=r["failed_checks"], checks=r["checks"],
            agent_survival=r["agent_survival"], rule_survival=r["rule_survival"],
            mean_return=r["mean_return"])
    assert seeds["chosen"] == choose(standings)
    assert [r["seed"] for r in seeds["rows"] if r["chosen"]] == [seeds["chosen"]]
    chosen = next(r for r in seeds["rows"] if r["chosen"])
    own = json.loads((out / SEEDS_DIR / f"seed-{seeds['chosen']}" / "report.json").read_text())
    assert report["gate"] == own["gate"] and report["headline"] == own["headline"]
    # the chosen policy is that seed's checkpoint, and it is what the bundle exports
    train_dir = results[1].out_dir
    assert (out / CHOSEN_DIR / "policy.zip").read_bytes() == \
        (train_dir / chosen["checkpoint"]).read_bytes()
    assert json.loads((out / CHOSEN_DIR / "meta.json").read_text())["chosen"]["seed"] == \
        seeds["chosen"]
    assert chosen_policy_dir(train_dir, out) == out / CHOSEN_DIR
    assert validate.summary["metrics"]["seed"] == seeds["chosen"]
    md = (out / "report.md").read_text()
    assert "## Seeds" in md and f"| {seeds['chosen']} (chosen) |" in md
    table = md.split("## Seeds", 1)[1]
    assert [line.split("|")[1].strip() for line in table.splitlines()
            if line.startswith("| ") and "checkpoints/seed-" in line] == \
        [f"{s}{' (chosen)' if s == seeds['chosen'] else ''}" for s in (0, 1)]


def test_one_seed_keeps_the_train_stages_best(tmp_path):
    assert chosen_policy_dir(tmp_path / "train", tmp_path / "validate") == tmp_path / "train"
    assert chosen_policy_dir(tmp_path / "train", None) == tmp_path / "train"
