"""The CC-CV charge rule (twin.physics.battery) and the battery update it feeds."""

from __future__ import annotations

import math

import numpy as np
import pytest

from twin.physics.battery import charge_acceptance_W, terminal_current_A
from twin.physics.power import battery_update

SOC = np.array([0.0, 0.1, 0.5, 0.9, 1.0])
OCV = np.array([6.0, 6.9, 7.4, 8.0, 8.4])
CAP = 18.7 * 3600.0
R = 0.12


def _ocv(charge_J):
    return np.interp(charge_J / CAP, SOC, OCV)


def test_constant_current_far_from_full():
    """At 50 % the CV current (8.4 - 7.4) / 0.12 = 8.3 A is far above a 1.5 A charger: CC."""
    watts = charge_acceptance_W(0.5 * CAP, CAP, 60.0, 0.95, SOC, OCV, R, 8.4, 1.5)
    assert watts == pytest.approx((7.4 + 1.5 * R) * 1.5, rel=1e-12)


def test_constant_voltage_near_full_tapers():
    """Above 0.96 the CV current (V_cv - OCV) / R is below the 1.5 A charger and tapers to zero
    at the curve's top; the terminal voltage sits at the limit."""
    fractions = np.array([0.97, 0.99, 0.999, 1.0])
    watts = charge_acceptance_W(fractions * CAP, CAP, 60.0, 0.95, SOC, OCV, R, 8.4, 1.5)
    amps = (8.4 - _ocv(fractions * CAP)) / R
    assert np.all(amps < 1.5)
    np.testing.assert_allclose(watts, 8.4 * amps, rtol=1e-12, atol=1e-12)
    assert np.all(np.diff(watts) < 0.0) and watts[-1] == 0.0
    I_acc, volts = terminal_current_A(watts, _ocv(fractions * CAP), R, 8.4, 1.5)
    np.testing.assert_allclose(I_acc, amps, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(volts[:-1], 8.4, rtol=1e-12)
    assert np.all(volts <= 8.4 + 1e-12)


def test_a_step_cannot_charge_past_the_cv_point():
    """A low charge voltage stops the stored energy where OCV reaches it, whatever the step."""
    V_cv = 8.2  # OCV 8.2 V at soc 0.95
    start = 0.949 * CAP
    watts = charge_acceptance_W(start, CAP, 3600.0, 0.95, SOC, OCV, 1e-3, V_cv, math.inf)
    new, delivered = battery_update(np.array([start]), np.array([watts]), 3600.0, CAP, 0.95, 1.0)
    assert _ocv(new[0]) == pytest.approx(V_cv, abs=1e-9)
    assert delivered[0] == pytest.approx(watts)


def test_zero_resistance_charges_freely_to_the_top():
    watts = charge_acceptance_W(0.5 * CAP, CAP, 60.0, 1.0, SOC, OCV, 0.0, 8.4, math.inf)
    assert watts == pytest.approx(0.5 * CAP / 60.0)  # no taper: only the room left in the step
    assert charge_acceptance_W(CAP, CAP, 60.0, 1.0, SOC, OCV, 0.0, 8.4, math.inf) == 0.0


def test_energy_accounting_stored_is_accepted_times_eta():
    """What the battery reports taking in, times the charge efficiency, is what it stored; the
    panels' surplus past the acceptance is not drawn."""
    charge = np.array([0.5, 0.95, 0.999]) * CAP
    net = np.full(3, 40.0)  # more than the charger lets through near full
    dt, eta = 60.0, 0.95
    accepted = np.minimum(net, charge_acceptance_W(charge, CAP, dt, eta, SOC, OCV, R, 8.4, 2.0))
    new, power = battery_update(charge, accepted, dt, CAP, eta, 0.97)
    np.testing.assert_allclose(new - charge, power * eta * dt, rtol=1e-12)
    assert np.all(power < net)


@pytest.mark.parametrize("power", [-12.0, -0.5, 0.0, 0.5, 30.0])
def test_terminal_current_gives_back_the_power(power):
    ocv = 7.6
    amps, volts = terminal_current_A(np.float64(power), np.float64(ocv), R, 8.4, math.inf)
    assert volts * amps == pytest.approx(abs(power), rel=1e-12, abs=1e-15)
    assert volts == pytest.approx(ocv + math.copysign(1.0, power if power else -1.0) * amps * R)


def test_terminal_current_holds_a_recorded_step_power_within_the_limits():
    """A step's average power recorded at the step's end, where OCV has risen, is held to the
    CV current of that instant, so the reported voltage stays at the limit."""
    amps, volts = terminal_current_A(np.float64(20.0), np.float64(8.35), R, 8.4, math.inf)
    assert volts == pytest.approx(8.4) and amps == pytest.approx(0.05 / R)
    amps, volts = terminal_current_A(np.float64(20.0), np.float64(7.4), R, 8.4, 1.0)
    assert amps == 1.0


def test_the_rule_compiles():
    numba = pytest.importorskip("numba")
    f = numba.njit(charge_acceptance_W)
    for x in (0.3, 0.95, 0.9999):
        assert f(x * CAP, CAP, 60.0, 0.95, SOC, OCV, R, 8.4, 2.0) == pytest.approx(
            charge_acceptance_W(x * CAP, CAP, 60.0, 0.95, SOC, OCV, R, 8.4, 2.0), rel=1e-14)
