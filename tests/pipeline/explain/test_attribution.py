"""Integrated gradients over a policy, per operator feature, against the healthy baseline."""

from __future__ import annotations

import numpy as np
import pytest

from flight_bundle.inference import NumpyPolicy
from pipeline.explain.attribution import explain, integrated_gradients
from pipeline.explain.baseline import HealthyBaseline
from pipeline.explain.groups import feature_groups, readings
from pipeline.explain.sanity import nearest_case
from schemas.bundle import LayerMeta, PolicyMeta
from schemas.errors import StageError
from tests.pipeline import validate_policies as vp


def _obs(spec, battery=0.2, wheels=(0.1, -0.2, 0.05), rate=(0.002, 0.0, -0.001), sun=(0.6, 0.8, 0.0)):
    x = np.zeros(spec.size)
    scale = np.array([c.scale for c in spec.components])

    def put(name, v):
        x[spec.index(name)] = v / scale[spec.index(name)]

    put("battery_charge_fraction", battery)
    for i, w in enumerate(wheels):
        put(f"wheel_speed_fraction[{i}]", w)
    for i, w in enumerate(rate):
        put(f"omega_BN_B[{i}]", w)
    for i, s in enumerate(sun):
        put(f"sun_B[{i}]", s)
    put("r_BN_N[0]", 6.9e6)
    put("v_BN_N[1]", 7.6e3)
    put("sigma_BN[2]", 0.3)
    return x


def _mlp(spec, n_actions=3, seed=0, activation="tanh"):
    rng = np.random.default_rng(seed)
    d = spec.size
    arrays = {"w0": rng.normal(0, 0.8, (16, d)), "b0": rng.normal(0, 0.2, 16),
              "w1": rng.normal(0, 0.8, (n_actions, 16)), "b1": rng.normal(0, 0.2, n_actions)}
    meta = PolicyMeta(
        layers=(LayerMeta(weight="w0", bias="b0", activation=activation),
                LayerMeta(weight="w1", bias="b1", activation="identity")),
        observation_names=spec.names, action_names=("drift", "charge", "desaturate"),
    )
    return NumpyPolicy(meta, arrays)


def test_a_battery_only_policy_attributes_to_the_battery_alone(lime):
    spec = lime.observation_spec
    wheels = [w.name for w in lime.reaction_wheels]
    exp = explain(vp.battery_only_policy(spec), spec, ("drift", "charge", "desaturate"),
                  _obs(spec), wheel_names=wheels)
    assert exp.action == "charge"
    assert exp.groups[0].key == "battery" and exp.groups[0].label == "battery %"
    assert exp.groups[0].value > 0.5  # low battery pushed toward charge
    assert all(abs(g.value) < 1e-9 for g in exp.groups[1:])
    assert exp.groups[0].reading == "20 %" and exp.groups[0].baseline_reading == "80 %"
    assert abs(exp.completeness_gap) < 1e-4


def test_a_wheels_only_policy_attributes_to_the_most_saturated_wheel(lime):
    spec = lime.observation_spec
    wheels = [w.name for w in lime.reaction_wheels]
    exp = explain(vp.wheels_only_policy(spec), spec, ("drift", "charge", "desaturate"),
                  _obs(spec, wheels=(0.1, -0.95, 0.3)), wheel_names=wheels)
    assert exp.action == "desaturate"
    assert exp.groups[0].key == f"wheel[{wheels[1]}]"
    assert exp.groups[0].reading == "95 %"
    others = [g for g in exp.groups if g.key != exp.groups[0].key]
    assert all(abs(g.value) < 0.02 for g in others)


@pytest.mark.parametrize("activation", ["tanh", "relu"])
def test_integrated_gradients_are_complete_for_an_mlp(lime, activation):
    spec = lime.observation_spec
    policy = _mlp(spec, activation=activation)
    rng = np.random.default_rng(3)
    x = np.stack([_obs(spec, battery=b, wheels=rng.uniform(-1, 1, 3)) for b in (0.05, 0.5, 0.95)])
    base = HealthyBaseline().state(spec, x)
    attr = integrated_gradients(policy.probs, x, base, steps=48)  # [n, A, d]
    change = policy.probs(x) - policy.probs(base)
    tol = 1e-5 if activation == "tanh" else 1e-2  # relu's kinks cost the quadrature accuracy
    np.testing.assert_allclose(attr.sum(axis=2), change, atol=tol)
    # Each row of probabilities sums to 1, so the attributions over actions cancel.
    np.testing.assert_allclose(attr.sum(axis=1), 0.0, atol=1e-6)


def test_the_baseline_holds_attitude_and_orbit_so_they_get_nothing(lime):
    spec = lime.observation_spec
    x = _obs(spec)
    base = HealthyBaseline(battery_charge=0.9).state(spec, x)
    for name in ("sigma_BN[2]", "r_BN_N[0]", "v_BN_N[1]"):
        assert base[spec.index(name)] == x[spec.index(name)]
    assert base[spec.index("battery_charge_fraction")] == pytest.approx(0.9)
    assert np.all(base[spec.feature_slice("sun_B")] == 0.0)
    assert np.all(base[spec.feature_slice("omega_BN_B")] == 0.0)
    exp = explain(_mlp(spec).probs, spec, ("drift", "charge", "desaturate"), x)
    by_key = {g.key: g for g in exp.groups}
    assert by_key["attitude"].value == 0.0 and by_key["orbit"].value == 0.0
    assert abs(by_key["sunlit"].value) > 0.0


def test_groups_and_readings_in_operator_units(lime):
    spec = lime.observation_spec
    wheels = [w.name for w in lime.reaction_wheels]
    keys = [g.key for g in feature_groups(spec, wheels)]
    assert keys == ["attitude", "body_rate", "orbit", "battery",
                    *[f"wheel[{w}]" for w in wheels], "sunlit"]
    r = readings(spec, _obs(spec, battery=0.34, rate=(0.0, 0.0, np.radians(1.2))), wheels)
    assert r["battery"] == "34 %" and r["body_rate"] == "1.20 deg/s" and r["sunlit"] == "yes"
    assert readings(spec, _obs(spec, sun=(0, 0, 0)), wheels)["sunlit"] == "no (umbra)"


def test_explain_refuses_a_wrong_observation_or_action(lime):
    spec = lime.observation_spec
    with pytest.raises(StageError, match="expected 19 values"):
        explain(vp.good_policy(spec), spec, ("drift", "charge", "desaturate"), np.zeros(4))
    with pytest.raises(StageError, match="no action 'slew'"):
        explain(vp.good_policy(spec), spec, ("drift", "charge", "desaturate"), _obs(spec),
                action="slew")


def test_nearest_sanity_case(lime):
    spec = lime.observation_spec
    cases = [
        {"name": "battery_low_sunlit_charge", "action": "charge", "mode": "expect",
         "lighting": "sunlit", "region": {"battery_charge": [0.0, 0.25]},
         "min_probability": 0.6, "pass_rate": 0.95, "passed": True},
        {"name": "wheels_high_desaturate", "action": "desaturate", "mode": "expect",
         "lighting": "any", "region": {"wheel_saturation": [0.85, 1.0]},
         "min_probability": 0.6, "pass_rate": 0.97, "passed": True},
    ]
    near = nearest_case(cases, spec, _obs(spec, battery=0.2), {"charge": 0.7})
    assert near.name == "battery_low_sunlit_charge" and near.distance == 0.0 and near.agrees
    near = nearest_case(cases, spec, _obs(spec, battery=0.2, sun=(0, 0, 0)), {"charge": 0.7})
    assert near.name == "wheels_high_desaturate"  # in umbra the sunlit case is far
    assert near.distance == pytest.approx(0.85 - 0.2)
    assert nearest_case([], spec, _obs(spec)) is None


def test_a_steep_trained_policy_is_refined_until_complete(lime):
    from pipeline.explain.attribution import GAP_TOL, complete_gradients
    from tests.pipeline.ops import console_world as cw

    spec = lime.observation_spec
    policy = NumpyPolicy(*cw.lime_agent(spec, lime.action_spec.names))
    _, obs, _ = cw.trajectory(spec, 96, 600.0, seed=2)
    base = HealthyBaseline().state(spec, obs)
    change = policy.probs(obs) - policy.probs(base)
    coarse = integrated_gradients(policy.probs, obs, base)  # one set of nodes
    assert np.abs(coarse.sum(axis=2) - change).max() > GAP_TOL  # steps over a switch
    attr, gap = complete_gradients(policy.probs, obs, base)
    assert gap.max() <= GAP_TOL
    np.testing.assert_allclose(attr.sum(axis=2), change, atol=GAP_TOL)
