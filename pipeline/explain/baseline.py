"""The declared healthy baseline: the state integrated gradients measure a recommendation from.

An attribution answers "what moved the agent away from what it does for a healthy satellite
here". The baseline sets the health inputs to declared healthy values and holds the rest at the
observed value:

* battery charge at :attr:`HealthyBaseline.battery_charge`;
* every wheel at :attr:`HealthyBaseline.wheel_saturation` (keeping its observed spin sign);
* body rates at zero;
* lighting: umbra (``sun_B`` the zero vector, ``eclipse`` 1), the reference in which a healthy
  satellite has nothing to do, so "sunlit" is credited whenever the Sun is in view;
* attitude and orbit position held at the observed values: where the satellite is and which way
  it points are not health conditions, so they receive no attribution by construction.
"""

from __future__ import annotations

import numpy as np
from pydantic import Field

from schemas.specs import Frozen, ObservationSpec

#: Observation features the baseline holds at the observed value (never attributed).
HELD_FEATURES = frozenset({"sigma_BN", "BN", "r_BN_N", "v_BN_N", "orbit_phase"})


class HealthyBaseline(Frozen):
    """The declared healthy state (fractions of capacity and of maximum safe wheel speed).

    Attributes:
        battery_charge: [fraction] Battery charge of the healthy state.
        wheel_saturation: [fraction] |wheel speed| / maximum safe speed of every wheel.
        body_rate_rad_s: [rad/s] Magnitude of the body rate (along the observed direction).
    """

    battery_charge: float = Field(default=0.8, ge=0.0, le=1.0)
    wheel_saturation: float = Field(default=0.0, ge=0.0, le=1.0)
    body_rate_rad_s: float = Field(default=0.0, ge=0.0)

    def state(self, spec: ObservationSpec, obs: np.ndarray) -> np.ndarray:
        """The baseline for normalised observations ``(d,)`` or ``(n, d)``, same shape."""
        obs = np.asarray(obs, dtype=np.float64)
        base = obs.copy()
        flat = base.reshape(-1, spec.size)
        scale = np.array([c.scale for c in spec.components])
        features = {c.feature for c in spec.components}
        if "battery_charge_fraction" in features:
            i = spec.index("battery_charge_fraction")
            flat[:, i] = self.battery_charge / scale[i]
        if "wheel_speed_fraction" in features:
            sl = spec.feature_slice("wheel_speed_fraction")
            sign = np.where(flat[:, sl] < 0, -1.0, 1.0)
            flat[:, sl] = sign * self.wheel_saturation / scale[sl]
        if "omega_BN_B" in features:
            sl = spec.feature_slice("omega_BN_B")
            w = flat[:, sl] * scale[sl]
            norm = np.linalg.norm(w, axis=1, keepdims=True)
            unit = np.divide(w, norm, out=np.zeros_like(w), where=norm > 0)
            flat[:, sl] = unit * self.body_rate_rad_s / scale[sl]
        if "sun_B" in features:
            flat[:, spec.feature_slice("sun_B")] = 0.0
        if "eclipse" in features:
            i = spec.index("eclipse")
            flat[:, i] = 1.0 / scale[i]
        return base
