"""Power: panel generation, loads and the battery.

Generation is ``sum_p area_p eff_p flux max(0, n_p . s_B) * sunlit``. Loads: the base load, the
attitude-control load in every action but drift, the payload and desaturation loads in their
actions, each wheel's base power plus its motoring power (``max(0, d(KE))/efficiency``; braking
returns nothing, as in Basilisk's ReactionWheelPower with zero mechanical-to-electrical
efficiency), and the rods' power. The battery stores ``net * eta_charge`` when charging and
gives ``net / eta_discharge`` when discharging, clipped to [0, capacity].
"""

from __future__ import annotations

import numpy as np


def panel_power(sun_B: np.ndarray, normals: np.ndarray, gain: np.ndarray, flux: np.ndarray):
    """[W] Panel power when sunlit: ``sum gain_p max(0, n_p . s_B) flux``."""
    cos = np.maximum(sun_B @ normals.T, 0.0)
    return (cos @ gain) * flux


def battery_update(
    charge_J: np.ndarray,
    net_W: np.ndarray,
    dt_s: float,
    capacity_J: float,
    eta_charge: float,
    eta_discharge: float,
) -> tuple[np.ndarray, np.ndarray]:
    """New stored energy [J] and the power [W] that actually went into the battery.

    Args:
        charge_J: [J] Stored energy.
        net_W: [W] Generation minus loads (+ charging).
        dt_s: [s] Time step.
        capacity_J: [J] Capacity.
        eta_charge: Fraction of charging power stored.
        eta_discharge: Fraction of drawn energy delivered to loads.
    """
    stored = np.where(net_W > 0.0, net_W * eta_charge, net_W / eta_discharge) * dt_s
    new = np.clip(charge_J + stored, 0.0, capacity_J)
    full = (new >= capacity_J) & (net_W > 0.0)
    delivered = np.where(full, (new - charge_J) / (dt_s * eta_charge), net_W)
    return new, delivered
