"""Input-space sampling and the clear-cut checks, on hand-written policies and lime's spec."""

from __future__ import annotations

import numpy as np
import pytest

from pipeline.validation import checks
from pipeline.validation.sampling import (
    Backgrounds,
    InputSpace,
    evaluate_probs,
    resolve_action,
    sample_grid,
)
from schemas.errors import ConfigError, StageError
from schemas.validate_settings import Grid, GridAxis, ValidateSettings
from tests.pipeline import validate_policies as vp

SETTINGS = ValidateSettings()
ACTIONS = ("drift", "charge", "desaturate")
KINDS = ACTIONS


@pytest.fixture(scope="module")
def setup(lime):
    spec = lime.observation_spec
    space = InputSpace(spec, [w.name for w in lime.reaction_wheels])
    return spec, space, vp.synthetic_backgrounds(spec)


def _grid(probs, space, bg, points=11, per_cell=16):
    grid = Grid(
        x=GridAxis(feature="wheel_saturation", points=points),
        y=GridAxis(feature="battery_charge", points=points),
    )
    return sample_grid(probs, space, grid, bg, per_cell, 3, seed=1)


def test_input_space_sets_saturation_keeping_signs(setup):
    spec, space, bg = setup
    obs = bg.obs[:4].copy()
    signs = np.where(obs[:, space.columns("wheel_saturation")] < 0, -1, 1)
    space.apply(obs, "wheel_saturation", np.full(4, 0.8))
    np.testing.assert_allclose(obs[:, space.columns("wheel_saturation")], 0.8 * signs)
    space.apply(obs, "wheel_saturation[rw_y]", np.full(4, 0.1))
    i = spec.index("wheel_speed_fraction[1]")
    np.testing.assert_allclose(np.abs(obs[:, i]), 0.1)
    assert np.allclose(np.abs(obs[:, spec.index("wheel_speed_fraction[0]")]), 0.8)
    space.apply(obs, "battery_charge", np.full(4, 0.25))
    np.testing.assert_allclose(obs[:, spec.index("battery_charge_fraction")], 0.25)


def test_input_space_errors_name_the_problem(setup):
    spec, space, _ = setup
    with pytest.raises(ConfigError, match=r"no reaction wheel 'rw_q'; have \['rw_x'"):
        space.columns("wheel_saturation[rw_q]")
    narrow = type(spec)(components=tuple(c for c in spec.components if "battery" not in c.name))
    with pytest.raises(ConfigError, match="'battery_charge' is not in the policy's observation"):
        InputSpace(narrow, ["rw_x", "rw_y", "rw_z"]).columns("battery_charge")


def test_grid_maps_the_good_policy_corners(setup):
    spec, space, bg = setup
    result = _grid(vp.good_policy(spec), space, bg)
    assert result.probs.shape == (11, 11, 3) and result.sampled.shape == (11, 11)
    np.testing.assert_allclose(result.probs.sum(-1), 1.0)
    arg = result.argmax  # [y = battery, x = saturation]
    assert ACTIONS[arg[0, 0]] == "charge"  # battery empty, wheels still
    assert ACTIONS[arg[-1, -1]] == "desaturate"  # battery full, wheels saturated
    assert ACTIONS[arg[-1, 0]] == "drift"  # healthy


def test_sampled_rendering_follows_the_probabilities(setup):
    spec, space, bg = setup
    uniform = lambda obs: np.full((len(obs), 3), 1 / 3)  # noqa: E731
    result = _grid(uniform, space, bg, points=30)
    share = np.bincount(result.sampled.ravel(), minlength=3) / result.sampled.size
    np.testing.assert_allclose(share, 1 / 3, atol=0.06)  # 900 cells: 3 sigma ~ 0.047


def test_policy_output_is_checked():
    obs = np.zeros((5, 4))
    with pytest.raises(StageError, match=r"expected probabilities of shape \[5, 3\], got \[5, 2\]"):
        evaluate_probs(lambda o: np.full((len(o), 2), 0.5), obs, 3)
    with pytest.raises(StageError, match="rows must sum to 1.*not logits"):
        evaluate_probs(lambda o: np.ones((len(o), 3)), obs, 3)


def test_backgrounds_select_lighting():
    bg = Backgrounds(obs=np.zeros((3, 2)), eclipse=np.array([False, False, False]))
    assert len(bg.select("sunlit")) == 3
    with pytest.raises(StageError, match="no eclipse background state among 3"):
        bg.select("eclipse")


def test_actions_resolve_by_name_then_kind():
    assert resolve_action("charge", ("idle", "charge"), ("drift", "charge"), "w") == 1
    assert resolve_action("drift", ("idle", "charge"), ("drift", "charge"), "w") == 0
    with pytest.raises(ConfigError, match="'payload': no action has that name or kind"):
        resolve_action("payload", ("idle",), ("drift",), "w")


def _cases(probs, spec, space, bg):
    return {
        c.name: checks.sanity_case(probs, space, bg, c, ACTIONS, KINDS, seed=3)
        for c in SETTINGS.sanity_cases
    }


def test_sanity_cases_pass_the_good_policy(setup):
    spec, space, bg = setup
    results = _cases(vp.good_policy(spec), spec, space, bg)
    assert all(r["passed"] for r in results.values()), results
    assert results["battery_low_sunlit_charge"]["pass_rate"] == 1.0


def test_sanity_cases_catch_constant_policies(setup):
    spec, space, bg = setup
    drift = _cases(vp.constant_policy(0), spec, space, bg)
    assert not drift["battery_low_sunlit_charge"]["passed"]
    assert not drift["wheels_high_desaturate"]["passed"]
    assert drift["wheels_low_not_desaturate"]["passed"] and drift["battery_full_not_charge"]["passed"]
    # the contrast cases are what a lazy always-X policy fails
    assert not _cases(vp.constant_policy(1), spec, space, bg)["battery_full_not_charge"]["passed"]
    desat = _cases(vp.constant_policy(2), spec, space, bg)
    assert not desat["wheels_low_not_desaturate"]["passed"]
    assert desat["wheels_low_not_desaturate"]["pass_rate"] == 0.0


def _monotone(probs, space, bg):
    return {
        m.name: checks.monotone_response(probs, space, bg, m, ACTIONS, KINDS, 64, seed=4)
        for m in SETTINGS.monotone
    }


def test_monotone_response_passes_the_good_policy(setup):
    spec, space, bg = setup
    res = _monotone(vp.good_policy(spec), space, bg)
    assert res["desaturate_rises_with_wheels"]["rise"] > 0.8
    assert res["charge_rises_as_battery_falls"]["rise"] > 0.8
    assert all(r["passed"] for r in res.values())


@pytest.mark.parametrize(
    ("make", "fails"),
    [
        (vp.battery_only_policy, "desaturate_rises_with_wheels"),
        (vp.wheels_only_policy, "charge_rises_as_battery_falls"),
        (vp.eclipse_policy, "charge_rises_as_battery_falls"),
    ],
)
def test_monotone_response_fails_one_input_and_eclipse_policies(setup, make, fails):
    spec, space, bg = setup
    res = _monotone(make(spec), space, bg)
    assert not res[fails]["passed"]
    assert abs(res[fails]["rise"]) < 0.05


def test_responsiveness_is_zero_for_always_drift(setup):
    spec, space, bg = setup
    drift = checks.responsiveness(_grid(vp.constant_policy(0), space, bg), ACTIONS, 0.05)
    assert drift["action_change"] == 0.0 and drift["probability_spread"] == 0.0
    assert not drift["passed"] and drift["modal_action"] == "drift"
    good = checks.responsiveness(_grid(vp.good_policy(spec), space, bg), ACTIONS, 0.05)
    assert good["passed"] and good["action_change"] > 0.3


def test_randomized_weights_change_a_numpy_mlp(setup):
    from pipeline.training.trained import NumpyMlp

    spec, space, bg = setup
    rng = np.random.default_rng(0)
    d = spec.size
    mlp = NumpyMlp(
        hidden=((rng.normal(0, 1, (8, d)), np.zeros(8)),),
        logits=(rng.normal(0, 3, (3, 8)), np.zeros(3)),
        activation="tanh",
    )
    fresh = checks.randomized_probs(mlp, seed=1)
    assert fresh is not None
    trained = _grid(mlp.probs, space, bg)
    same = checks.compare_grids(trained, _grid(mlp.probs, space, bg), 0.1)
    assert same["mean_total_variation"] == 0.0 and not same["passed"]
    assert checks.compare_grids(trained, _grid(fresh, space, bg), 0.1)["passed"]
    assert checks.randomized_probs(vp.good_policy(spec), seed=1) is None


def test_randomized_weights_reset_a_torch_policy():
    torch = pytest.importorskip("torch")

    class Dist:
        def __init__(self, logits):
            self.distribution = torch.distributions.Categorical(logits=logits)

    class Net(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.body = torch.nn.Sequential(torch.nn.Linear(4, 8), torch.nn.Tanh())
            self.head = torch.nn.Linear(8, 3)

        def get_distribution(self, x):
            return Dist(self.head(self.body(x)))

    class Model:
        policy = Net()

    class Trained:
        model = Model()

        def probs(self, obs):
            with torch.no_grad():
                x = torch.as_tensor(np.asarray(obs, dtype=np.float32))
                return self.model.policy.get_distribution(x).distribution.probs.numpy()

    trained = Trained()
    before = trained.model.policy.head.weight.detach().clone()
    fresh = checks.randomized_probs(trained, seed=5)
    obs = np.random.default_rng(0).normal(size=(32, 4))
    assert np.abs(fresh(obs) - trained.probs(obs)).max() > 1e-3
    assert torch.equal(trained.model.policy.head.weight, before)  # the original is untouched
    np.testing.assert_allclose(fresh(obs), checks.randomized_probs(trained, seed=5)(obs))


def test_rule_based_reference_reads_battery_wheels_and_lighting(lime):
    probs = checks.rule_based_probs(lime)
    spec = lime.observation_spec
    scale = np.array([c.scale for c in spec.components])
    raw = np.zeros((4, spec.size))
    raw[:, spec.feature_slice("battery_charge_fraction")] = [[0.05], [0.05], [0.9], [0.9]]
    raw[:, spec.feature_slice("wheel_speed_fraction")] = [[0.1] * 3, [0.1] * 3, [0.9] * 3, [0.1] * 3]
    raw[:, spec.feature_slice("sun_B")] = [[0, 0, -1], [0, 0, 0], [0, 0, -1], [0, 0, -1]]  # 1: umbra
    p = probs(raw / scale)
    assert np.array_equal(p.sum(axis=1), np.ones(4))
    assert [ACTIONS[i] for i in p.argmax(axis=1)] == ["charge", "drift", "desaturate", "drift"]


def test_rule_based_reference_needs_what_the_rule_reads(lime):
    features = tuple(f for f in lime.observation.features if f.name != "battery_charge_fraction")
    blind = lime.model_copy(update={"observation": lime.observation.model_copy(
        update={"features": features})})
    assert checks.rule_based_probs(blind) is None
    unlit = tuple(f for f in lime.observation.features if f.name != "sun_B")
    dark = lime.model_copy(update={"observation": lime.observation.model_copy(
        update={"features": unlit})})
    assert checks.rule_based_probs(dark) is None
