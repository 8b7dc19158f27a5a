"""Trials whose warm start inputs are identical clone once: a later trial loads the first one's
clone (its checkpoint 0 is the same policy); a trial with other inputs clones afresh."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import torch

from pipeline.stages.train import TrainStage
from pipeline.training.algorithms import algorithm
from pipeline.training.warm_start import CACHE_ENV, clone_inputs
from pipeline.tune.study import CLONES_DIR, Study, run_study
from schemas.loader import load_mission
from tests.pipeline.tiny import SMALL_WARM_START, TINY_TRAIN, NoTwin
from tests.pipeline.tune.test_screen import FakeValidate

ROOT = Path(__file__).resolve().parents[3]
#: lime on the real twin (the teacher flies it) at a few seconds per trial.
FIXED = [*TINY_TRAIN, *SMALL_WARM_START, "train.timesteps=256", "train.eval_episodes=1",
         'train.eval_duration="0.5 day"']


def test_clone_inputs_leave_out_the_learners_hyperparameters_only(lime_path):
    base = load_mission(lime_path, FIXED)
    same = ["train.learning_rate=1e-3", "train.ent_coef=0.02", "train.gamma=0.9",
            "train.warm_start.critic_updates=7", "reward.terms.1.weight=-9.0",
            "train.timesteps=999", "validate.survival_episodes=3"]
    for override in same:
        assert clone_inputs(load_mission(lime_path, [*FIXED, override]), 0) == \
            clone_inputs(base, 0), override
    other = ["train.warm_start.explore=0.3", "train.warm_start.states=1024", "train.n_envs=2",
             "train.net_arch=[32, 32]", 'train.episode_duration="2 day"', "train.activation=relu"]
    for override in other:
        assert clone_inputs(load_mission(lime_path, [*FIXED, override]), 0) != \
            clone_inputs(base, 0), override
    assert clone_inputs(base, 1) != clone_inputs(base, 0)


def _mission(tmp_path: Path) -> Path:
    missions = tmp_path / "missions"
    shutil.copytree(ROOT / "missions", missions)
    path = missions / "lime.yaml"
    path.write_text((ROOT / "missions" / "lime.yaml").read_text() + """
tune:
  screen: null
  space:
    train.learning_rate: {choices: [3.0e-4, 1.0e-3]}
    train.warm_start.explore: {choices: [0.2, 0.3]}
""")
    return path


def _ckpt0(run_dir: str):
    zip_path = Path(run_dir) / "train" / "checkpoints" / "seed-0" / "ckpt-000000000.zip"
    return algorithm("ppo").load(zip_path).policy.state_dict()


def _fresh_clone(mission):
    """The clone made without a cache for this mission (seed 0), as the train stage makes it."""
    from pipeline.training.evaluation import twin_vec_env
    from pipeline.training.learner import learner_env, new_model
    from pipeline.training.starts import training_mission
    from pipeline.training.warm_start import warm_start

    t = mission.train
    vec = learner_env(twin_vec_env, training_mission(mission), t.n_envs, 0, t.episode_duration)
    try:
        model = new_model(t, vec, 0, None)
        warm_start(model, mission, 0)
    finally:
        vec.close()
    return model.policy.state_dict()


def test_a_trial_with_the_same_warm_start_inputs_loads_the_clone(tmp_path, monkeypatch):
    monkeypatch.delenv(CACHE_ENV, raising=False)
    mission, out = _mission(tmp_path), tmp_path / "tune"
    study = Study(mission, FIXED, out)  # trial 0: lime's own (learning rate 3e-4, explore 0.2)
    trial0 = load_mission(mission, FIXED)
    explore = trial0.train.warm_start.explore
    study.study.enqueue_trial({"train.learning_rate": 1e-3, "train.warm_start.explore": explore})
    study.study.enqueue_trial({"train.learning_rate": 1e-3, "train.warm_start.explore": 0.3})
    result = run_study(mission, FIXED, out, trials=3,
                       stages=[NoTwin(), TrainStage(), FakeValidate()])
    by = {r.number: r for r in result.results}
    assert all(r.state == "complete" for r in by.values()), [r.error for r in by.values()]
    ws = {n: json.loads((Path(r.run_dir) / "train" / "checkpoints" / "seed-0" /
                         "warm_start.json").read_text()) for n, r in by.items()}
    assert "reused_from" not in ws[0] and "reused_from" not in ws[2]  # other explore: cloned
    assert ws[1]["reused_from"].startswith(str(out / CLONES_DIR))
    assert len(list((out / CLONES_DIR).iterdir())) == 2
    assert ws[1]["held_out_agreement"] == ws[0]["held_out_agreement"]
    first, reused, other = _ckpt0(by[0].run_dir), _ckpt0(by[1].run_dir), _ckpt0(by[2].run_dir)
    assert all(torch.equal(first[k], reused[k]) for k in first)  # the same checkpoint 0
    assert not all(torch.equal(first[k], other[k]) for k in first)
    # Loading is faithful: trial 1's own clone, made afresh, is the one it loaded.
    own = _fresh_clone(load_mission(mission, by[1].overrides))
    assert all(torch.equal(own[k], reused[k]) for k in own)
    assert CACHE_ENV not in __import__("os").environ  # the study leaves no setting behind
