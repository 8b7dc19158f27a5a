"""The orbit model against textbook values."""

from __future__ import annotations

import math

import numpy as np
import pytest

from schemas.orbit import MU_EARTH, R_EARTH, Orbit
from twin.physics.orbit import OrbitModel


def _orbit(**fields) -> Orbit:
    return Orbit(epoch="2021-03-20T12:00:00Z", **fields)


def test_orbital_period_500km_matches_textbook():
    # Vallado, Fundamentals of Astrodynamics, eq. 2-52: T = 2 pi sqrt(a^3 / mu).
    # At 500 km: a = 6878.14 km -> T = 5676.98 s (94.6 min).
    model = OrbitModel.from_orbit(_orbit(altitude="500 km", inclination="51.6 deg", j2=False))
    assert model.period_s == pytest.approx(5676.98, abs=0.05)
    r0, v0 = model.state(np.array(0.3), np.array(0.0))
    r1, v1 = model.state(np.array(0.3), np.array(model.period_s))
    np.testing.assert_allclose(r1, r0, atol=1e-3)
    assert np.linalg.norm(v0) == pytest.approx(math.sqrt(MU_EARTH / (R_EARTH + 500e3)), rel=1e-12)


def test_j2_nodal_regression_of_a_sun_synchronous_orbit():
    # A 700 km orbit at 98.19 deg is Sun-synchronous: the node advances 360 deg per tropical
    # year, 1.991e-7 rad/s (Vallado, example 9-4; Wertz, SMAD table 6-3).
    model = OrbitModel.from_orbit(_orbit(altitude="700 km", inclination="98.19 deg"))
    assert model.raan_rate == pytest.approx(2 * math.pi / (365.2422 * 86400), rel=0.01)


# --------------------------------------------------------------------- one orbit (issue 24)
from datetime import UTC, datetime  # noqa: E402

from hypothesis import given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from schemas.orbit import J2_EARTH  # noqa: E402
from twin.physics.orbit import (  # noqa: E402
    Elements,
    mean_to_osculating,
    osculating_to_mean,
    state_from_elements,
)
from twin.physics.tle import sgp4_positions, teme_to_j2000  # noqa: E402

SIXU_TLE = (
    "1 25544U 98067A   21079.50000000  .00001264  00000-0  31621-4 0  9994",
    "2 25544  51.6443 208.9163 0003083 281.4546 196.8665 15.48919393274329",
)


def _j2_acceleration(r: np.ndarray) -> np.ndarray:
    """Point mass + J2 (Vallado eq. 8-30), the Basilisk engine's force model."""
    x, y, z = r
    r2 = float(r @ r)
    k = 1.5 * J2_EARTH * MU_EARTH * R_EARTH**2 / r2**2.5
    z2 = 5.0 * z * z / r2
    return -MU_EARTH * r / r2**1.5 + k * np.array([x * (z2 - 1), y * (z2 - 1), z * (z2 - 3)])


def _integrate(r: np.ndarray, v: np.ndarray, dt: float, steps: int, every: int) -> np.ndarray:
    """RK4 positions every ``every`` steps (the start included)."""
    out = [r]
    for k in range(steps):
        a1 = _j2_acceleration(r)
        a2 = _j2_acceleration(r + 0.5 * dt * v)
        a3 = _j2_acceleration(r + 0.5 * dt * v + 0.25 * dt * dt * a1)
        a4 = _j2_acceleration(r + dt * v + 0.5 * dt * dt * a2)
        r, v = (r + dt * v + dt * dt / 6.0 * (a1 + a2 + a3),
                v + dt / 6.0 * (a1 + 2 * a2 + 2 * a3 + a4))
        if (k + 1) % every == 0:
            out.append(r)
    return np.array(out)


_angles = st.floats(0.0, 2 * math.pi)


@settings(max_examples=60, deadline=None)
@given(a_km=st.floats(6600.0, 8000.0), e=st.floats(0.0, 0.05),
       i_deg=st.one_of(st.floats(1.0, 60.0), st.floats(67.0, 113.0), st.floats(120.0, 179.0)),
       raan=_angles, argp=_angles, M=_angles)
def test_mean_osculating_round_trip(a_km, e, i_deg, raan, argp, M):
    mean = Elements(a_km * 1e3, e, math.radians(i_deg), raan, argp, M)
    osc = mean_to_osculating(mean)
    back = osculating_to_mean(osc)
    r0, v0 = state_from_elements(mean_to_osculating(mean))
    r1, v1 = state_from_elements(mean_to_osculating(back))
    np.testing.assert_allclose(r1, r0, atol=1e-4)  # the same osculating state, to 0.1 mm
    np.testing.assert_allclose(v1, v0, atol=1e-7)
    assert float(back.a) == pytest.approx(mean.a, abs=1e-4)
    # The short-period terms are of order J2: kilometres in a, never more.
    assert abs(float(osc.a) - mean.a) < 3 * J2_EARTH * mean.a


def test_the_map_is_basilisks_clmeanoscmap():
    om = pytest.importorskip("Basilisk.utilities.orbitalMotion")
    from twin.physics.orbit import eccentric_anomaly, true_from_eccentric

    mean = Elements(6878e3, 0.01, math.radians(51.6), 0.3, 1.0, 2.0)
    ours = mean_to_osculating(mean)
    oe, out = om.ClassicElements(), om.ClassicElements()
    oe.a, oe.e, oe.i, oe.Omega, oe.omega = mean.a, mean.e, mean.i, mean.raan, mean.argp
    oe.f = float(true_from_eccentric(eccentric_anomaly(mean.M, mean.e), mean.e))
    om.clMeanOscMap(R_EARTH, J2_EARTH, oe, out, 1)
    assert float(ours.a) == pytest.approx(out.a, rel=1e-14)
    assert float(ours.e) == pytest.approx(out.e, rel=1e-12)
    assert float(ours.i) == pytest.approx(out.i, rel=1e-14)
    assert float(ours.raan) == pytest.approx(out.Omega, abs=1e-13)
    assert float(ours.argp) == pytest.approx(out.omega, abs=1e-11)


def test_a_circular_mean_orbit_does_not_depend_on_its_undefined_perigee():
    states = []
    for argp in (0.0, 1.0, 2.5):
        states.append(state_from_elements(mean_to_osculating(
            Elements(6878e3, 0.0, 0.9, 0.3, argp, 1.2 - argp))))
    for r, v in states[1:]:
        np.testing.assert_allclose(r, states[0][0], atol=1e-6)
        np.testing.assert_allclose(v, states[0][1], atol=1e-9)


def test_osculating_file_elements_are_the_start_state():
    orbit = _orbit(altitude="500 km", inclination="51.6 deg", raan="20 deg", true_anomaly="30 deg")
    model = OrbitModel.from_orbit(orbit)
    r, v = model.state(np.array(model.M0_rad), np.array(0.0))
    u = math.radians(30.0)
    r_file, v_file = state_from_elements(Elements(R_EARTH + 500e3, 0.0, math.radians(51.6),
                                                  math.radians(20.0), 0.0, u))
    np.testing.assert_allclose(r, r_file, atol=1e-4)
    np.testing.assert_allclose(v, v_file, atol=1e-7)
    # Read as mean elements the same numbers are another orbit, kilometres away.
    mean = OrbitModel.from_orbit(orbit.model_copy(update={"elements": "mean"}))
    assert mean.a_m == R_EARTH + 500e3
    r_mean, _ = mean.state(np.array(mean.M0_rad), np.array(0.0))
    assert np.linalg.norm(r_mean - r_file) > 1e3


def test_position_follows_a_numerical_j2_orbit_over_a_day():
    # The aim of issue 24: within 1 km of point mass + J2 over one day (500 km, 51.6 deg).
    model = OrbitModel.from_orbit(_orbit(altitude="500 km", inclination="51.6 deg"))
    r0, v0 = model.state(np.array(model.M0_rad), np.array(0.0))
    dt, every = 20.0, 30
    ref = _integrate(r0, v0, dt, int(86400 / dt), every)
    t = np.arange(len(ref)) * dt * every
    r, _ = model.state(np.full_like(t, model.M0_rad), t)
    err = np.linalg.norm(r - ref, axis=1)
    assert err.max() < 1e3
    # The same numbers read as mean elements (the twin before issue 24) drift kilometres away.
    orbit = _orbit(altitude="500 km", inclination="51.6 deg", elements="mean")
    as_mean = OrbitModel.from_orbit(orbit)
    r_mean, _ = as_mean.state(np.full_like(t, as_mean.M0_rad), t)
    assert np.linalg.norm(r_mean - ref, axis=1).max() > 20e3


def test_phase_of_puts_the_model_back_where_it_was():
    model = OrbitModel.from_orbit(_orbit(altitude="500 km", inclination="51.6 deg"))
    r, _ = model.state(np.array(1.234), np.array(5000.0))
    assert model.phase_of(r, 5000.0) == pytest.approx(1.234, abs=1e-9)


def test_critical_inclination_is_refused():
    from schemas.errors import ConfigError

    with pytest.raises(ConfigError, match="orbit.inclination: 63.40 deg .* critical inclination"):
        OrbitModel.from_orbit(_orbit(altitude="500 km", inclination="63.4 deg"))


def test_teme_to_j2000_matches_vallado_example_3_15():
    # Vallado, Fundamentals of Astrodynamics (4th ed.), example 3-15: TEME -> J2000 at
    # 2004-04-06 07:51:28.386009 UTC.
    when = datetime(2004, 4, 6, 7, 51, 28, 386009, tzinfo=UTC)
    r_teme = np.array([5094.18016210, 6127.64465950, 6380.34453270])  # km
    r_j2000 = np.array([5102.50895790, 6123.01140070, 6378.13692820])
    np.testing.assert_allclose(teme_to_j2000(when) @ r_teme, r_j2000, atol=2e-3)  # 2 m


def test_tle_model_follows_sgp4_over_a_day():
    # The TLE's state at its epoch is SGP4's; after a day the J2 model is within 10 km of SGP4
    # (what remains: drag, J3 and J4, SGP4's own theory).
    model = OrbitModel.from_orbit(Orbit(tle=SIXU_TLE))
    t = np.arange(0.0, 86400.0 + 1, 600.0)
    ref = sgp4_positions(SIXU_TLE, t)
    r, _ = model.state(np.full_like(t, model.M0_rad), t)
    err = np.linalg.norm(r - ref, axis=1)
    assert err[0] < 1.0
    assert err.max() < 10e3


def test_an_eccentricity_past_the_kepler_solver_is_refused():
    from schemas.errors import ConfigError

    with pytest.raises(ConfigError, match=r"orbit.eccentricity: 0.600, but .* e <= 0.5"):
        OrbitModel.from_orbit(_orbit(semi_major_axis="20000 km", eccentricity=0.6,
                                     inclination="28 deg"))


def test_interval_states_interpolate_the_short_period_terms_to_metres():
    # What the fast engine samples inside a decision interval: exact at the nodes, within a few
    # metres (and cm/s) of the exact map between them, for 60 s to 30 min intervals.
    model = OrbitModel.from_orbit(_orbit(semi_major_axis="6871 km", inclination="51.6 deg"))
    t0, M0 = np.array([0.0, 1234.0, 5e4]), np.array([0.1, 2.0, 4.0])
    for interval in (60.0, 300.0, 1800.0):
        nodes = model.interval_nodes(interval)
        offsets = np.append((np.arange(30) + 0.5) * interval / 30, interval)
        r, v = model.interval_states(M0, t0, offsets, nodes)
        r_ref, v_ref = model.state(M0[:, None], t0[:, None] + offsets)
        assert np.abs(r - r_ref).max() < 5.0
        assert np.abs(v - v_ref).max() < 0.05
        np.testing.assert_allclose(r[:, -1], r_ref[:, -1], atol=1e-6)  # the end is a node
        np.testing.assert_allclose(v[:, -1], v_ref[:, -1], atol=1e-9)
    # Without the interpolated part the samples would be kilometres off.
    r_mean, _ = model.mean_state(M0[:, None], t0[:, None] + offsets)
    assert np.abs(r_mean - r_ref).max() > 1e3


def test_orbit_elements_default_to_osculating_and_a_tle_refuses_them():
    from pydantic import ValidationError

    assert _orbit(altitude="500 km").element_kind == "osculating"
    assert Orbit(tle=SIXU_TLE).element_kind == "tle"
    with pytest.raises(ValidationError, match="a TLE's elements are SGP4's own"):
        Orbit(tle=SIXU_TLE, elements="mean")
