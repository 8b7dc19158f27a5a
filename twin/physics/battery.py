"""The battery's charge acceptance: constant current, then constant voltage (CC-CV).

A lithium cell's charger holds the charging current at ``I_cc`` (or whatever the panels give)
until the terminal voltage ``V = OCV(soc) + I R`` reaches the charge voltage ``V_cv``, then holds
``V_cv`` while the current tapers: ``I = min(I_cc, (V_cv - OCV(soc)) / R)``. The battery accepts
``V I`` at its terminals; the panels' surplus beyond that is not drawn. Over a step ``dt`` the
stored energy also stops where the open-circuit voltage reaches ``V_cv`` (the current tapers to
zero there), so a coarse step cannot charge past it.

:func:`charge_acceptance_W` is the one rule every engine's battery block calls (the numpy paths
with arrays, the compiled kernels with scalars: it uses only what numba compiles).
:func:`terminal_current_A` turns the power a state records back into the current and terminal
voltage its telemetry reports.
"""

from __future__ import annotations

import numpy as np

#: [ohm] Floor on the resistance in the CV current (a zero-resistance cell charges freely to
#: the charge voltage's open-circuit state of charge).
_R_FLOOR = 1e-12


def charge_acceptance_W(charge_J, capacity_J, dt_s, eta_charge, soc_curve, ocv_curve,
                        resistance_ohm, charge_voltage_V, charge_current_A):
    """[W] The most power the battery accepts at its terminals over a step from ``charge_J``.

    Args:
        charge_J: [J] Stored energy at the step's start (scalar or array).
        capacity_J: [J] Capacity (scalar or array like ``charge_J``).
        dt_s: [s] Step.
        eta_charge: Fraction of the accepted power stored.
        soc_curve: State-of-charge points of the open-circuit voltage curve (ascending).
        ocv_curve: [V] Open-circuit voltage at each point (ascending).
        resistance_ohm: [ohm] Internal resistance (scalar or array like ``charge_J``).
        charge_voltage_V: [V] The constant-voltage limit ``V_cv``.
        charge_current_A: [A] The constant-current limit ``I_cc`` (``inf``: none).
    """
    R = np.maximum(resistance_ohm, _R_FLOOR)
    ocv = np.interp(charge_J / capacity_J, soc_curve, ocv_curve)
    current = np.minimum(charge_current_A, np.maximum(charge_voltage_V - ocv, 0.0) / R)
    power = (ocv + current * R) * current
    # the energy where the open-circuit voltage reaches V_cv: the CV current is zero there
    top_J = np.interp(charge_voltage_V, ocv_curve, soc_curve) * capacity_J
    return np.minimum(power, np.maximum(top_J - charge_J, 0.0) / (eta_charge * dt_s))


def terminal_current_A(power_W, ocv_V, resistance_ohm, charge_voltage_V, charge_current_A):
    """[A] ``|I|`` with ``|P| = V |I|`` at the terminals, ``V = OCV + I R`` charging (``P > 0``)
    and ``OCV - |I| R`` discharging; a charging current is held within the CC-CV limits at the
    instant's open-circuit voltage (the taper a recorded step-average power can overrun).

    Returns the current and the terminal voltage (scalars or arrays like ``power_W``).
    """
    P = np.abs(power_W)
    R = np.maximum(resistance_ohm, 0.0)
    charging = power_W > 0.0
    root = np.sqrt(np.maximum(ocv_V * ocv_V + np.where(charging, 4.0, -4.0) * R * P, 0.0))
    current = 2.0 * P / (ocv_V + root)  # the quadratic's root, stable as R -> 0
    cap = np.minimum(charge_current_A,
                     np.maximum(charge_voltage_V - ocv_V, 0.0) / np.maximum(R, _R_FLOOR))
    current = np.where(charging, np.minimum(current, cap), current)
    return current, ocv_V + np.where(charging, 1.0, -1.0) * current * R


__all__ = ["charge_acceptance_W", "terminal_current_A"]
