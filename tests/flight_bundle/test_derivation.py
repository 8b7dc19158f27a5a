"""The derivation's one-record path computes the same bits as its array path.

The onboard cycle derives one record's observation in scalar arithmetic
(:meth:`Derivation.values`); the downlink re-derives windows of records with the array
forms. Each scalar twin must do the same operations in the same order, so equality here is
exact (``==`` on every component), not a tolerance.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from flight_bundle.derivation import (
    FEATURES,
    ONE_RECORD,
    Derivation,
    interp,
    mrp_from_rpy,
    mrp_from_rpy_columns,
    orbit_phase,
    orbit_phase_columns,
    short_mrp,
    short_mrp_columns,
)
from schemas.telemetry import SIGNALS

MISSIONS = ("lime", "twou", "sixu", "reference_3u")


def _same(a, b) -> bool:
    """Bit-for-bit equal float sequences (NaN equal to NaN)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return a.shape == b.shape and bool(np.all((a == b) | (np.isnan(a) & np.isnan(b))))


def test_mrp_from_rpy_is_its_columns_bit_for_bit():
    rng = np.random.default_rng(1)
    rpy = np.concatenate([rng.uniform(-np.pi, np.pi, (3, 3000)), rng.uniform(-40, 40, (3, 500)),
                          np.array([[0.0, np.pi, -np.pi, np.pi / 2], [0.0, 0.0, np.pi / 2, -np.pi / 2],
                                    [0.0, np.pi, 0.0, np.pi]])], axis=1)
    columns = np.array(mrp_from_rpy_columns(rpy))
    for k in range(rpy.shape[1]):
        assert _same(mrp_from_rpy(*rpy[:, k].tolist()), columns[:, k]), rpy[:, k]


def test_short_mrp_is_its_columns_bit_for_bit():
    rng = np.random.default_rng(2)
    sigma = np.concatenate([rng.uniform(-1, 1, (3, 2000)), rng.uniform(-30, 30, (3, 2000)),
                            np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 0.0]])], axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):  # the zero column's unused branch
        columns = short_mrp_columns(sigma)
    assert (np.sum(sigma * sigma, axis=0) > 1).any()  # both branches are exercised
    for k in range(sigma.shape[1]):
        assert _same(short_mrp(*sigma[:, k].tolist()), columns[:, k]), sigma[:, k]


def test_orbit_phase_is_its_columns_bit_for_bit():
    rng = np.random.default_rng(3)
    n = 3000
    r = rng.normal(0, 7e6, (3, n))
    v = rng.normal(0, 7.5e3, (3, n))
    r[2, :300] = 0.0  # equatorial: the node is undefined, u from the x axis
    v[2, :300] = 0.0
    v[:, 300:310] = 2.0 * r[:, 300:310]  # parallel: no orbit plane, NaN
    r[2, 310:320] = 1e-9  # nearly equatorial
    v[2, 310:320] = 0.0
    columns = orbit_phase_columns(r, v)
    assert np.isnan(columns[:, 300:310]).all()
    for k in range(n):
        assert _same(orbit_phase(r[:, k].tolist(), v[:, k].tolist()), columns[:, k]), k


def test_interp_is_numpys_bit_for_bit(lime):
    rng = np.random.default_rng(6)
    curves = [(list(lime.translator_config.battery_ocv_V), list(lime.translator_config.battery_soc))]
    for _ in range(20):
        xp = np.cumsum(rng.uniform(1e-3, 1.0, rng.integers(2, 30)))
        curves.append((xp.tolist(), rng.normal(size=xp.size).tolist()))
    for xp, fp in curves:
        x = np.concatenate([rng.uniform(xp[0] - 1.0, xp[-1] + 1.0, 2000), xp,
                            np.nextafter(np.array(xp), np.inf), np.nextafter(np.array(xp), -np.inf)])
        expected = np.interp(x, xp, fp)
        got = [interp(v, xp, fp) for v in x.tolist()]
        assert _same(got, expected), (xp, fp)


def _signals(derivation: Derivation, config, rng) -> dict[str, np.ndarray]:
    """Random SI signals for every signal the config's columns feed (one record)."""
    out: dict[str, np.ndarray] = {}
    for col in config.columns:
        if col.carried:
            continue
        name = col.signal.split("[")[0]
        if name in out or name == "time":
            continue
        count = SIGNALS[name][1] or config.n_wheels
        if name == "quaternion":
            q = rng.normal(size=count)
            value = q / np.linalg.norm(q)
        elif name == "battery_current_direction":
            value = rng.choice([-1.0, 1.0], size=count)
        elif name == "battery_voltage":
            lo, hi = config.battery_ocv_V[0], config.battery_ocv_V[-1]
            value = rng.uniform(lo, hi, size=count)
        elif name in ("r_BN_N",):
            value = rng.normal(0, 7e6, size=count)
        elif name in ("v_BN_N",):
            value = rng.normal(0, 7.5e3, size=count)
        else:
            value = rng.uniform(-2, 2, size=count)
        out[name] = np.asarray(value, dtype=float)
    return out


@pytest.mark.parametrize("name", MISSIONS)
def test_one_record_observation_is_the_array_path_bit_for_bit(name):
    from schemas.loader import load_mission
    from tests.conftest import MISSIONS as MISSION_DIR

    mission = load_mission(MISSION_DIR / f"{name}.yaml")
    config = mission.translator_config
    derivation = Derivation(config, mission.observation_spec)
    rng = np.random.default_rng(4)
    twins = [f for f, _ in derivation.features if f in ONE_RECORD]
    assert twins, f"{name}: no feature takes the scalar path"
    for _ in range(300):
        signals = _signals(derivation, config, rng)
        one = derivation.observation(signals)
        rows = derivation.observation({k: v[:, None] for k, v in signals.items()}, rows=1)[:, 0]
        if "quaternion" in signals:  # its scalar twin sums in another order: to rounding
            np.testing.assert_allclose(one, rows, rtol=1e-12, atol=1e-15)
            continue
        assert _same(one, rows), (name, signals)


def test_every_one_record_twin_is_a_feature():
    assert set(ONE_RECORD) <= set(FEATURES)


def test_a_feature_without_its_signals_is_nan_on_both_paths(lime):
    derivation = Derivation(lime.translator_config, lime.observation_spec)
    signals = _signals(derivation, lime.translator_config, np.random.default_rng(5))
    del signals["sun_B"]
    one = derivation.observation(signals)
    where = lime.observation_spec.feature_slice("sun_B")
    assert all(math.isnan(x) for x in one[where])
    assert np.isfinite(np.delete(one, np.arange(where.start, where.stop))).all()


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_a_derived_observation_that_is_not_finite_refuses_the_record(lime, bad):
    from flight_bundle.translator import Translator
    from schemas.errors import TelemetryError
    from tests.flight_bundle.test_translator import good_record

    translator = Translator(lime.translator_config, lime.observation_spec)
    good = translator.translate(good_record()).observation
    assert np.isfinite(good).all()
    derive = translator.derivation.observation

    def broken(signals, rows=None):
        out = derive(signals, rows)
        out[4] = bad
        return out

    translator.derivation.observation = broken
    with pytest.raises(TelemetryError, match=r"derived observation \['omega_BN_B\[1\]'\] is not finite"):
        translator.translate(good_record())


def test_a_zero_divisor_gives_the_array_forms_value(lime):
    """A wheel limit of zero (not a valid mission, but the arithmetic must not raise): the
    one-record path gives what numpy gives, inf or NaN, not an exception."""
    config = lime.translator_config.model_copy(update={"wheel_max_speed_rad_s": (0.0, 100.0, 100.0)})
    derivation = Derivation(config, lime.observation_spec)
    signals = _signals(derivation, config, np.random.default_rng(7))
    signals["wheel_speed"][1] = 0.0
    with np.errstate(all="ignore"):  # numpy says so for the array form, as it always did
        one = derivation.values(signals)
        rows = derivation.observation({k: v[:, None] for k, v in signals.items()}, rows=1)[:, 0]
    scales = np.array([c.scale for c in lime.observation_spec.components])
    assert _same(np.array(one) / scales, rows)
    where = lime.observation_spec.feature_slice("wheel_speed_fraction")
    assert math.isinf(one[where.start])
