"""The mission's wheel-speed failure rule (``episode.failure.wheel_speed_limit``), shared by the
engines, and the motor's torque cut-off at the speed limit.

A wheel is *at its limit* when ``|Omega| >= Omega_max``. The episode fails once a wheel has been
at its limit at every failure check for ``hold`` seconds: the check at which it first touched
starts the clock, any check below the limit stops it. With ``hold = 0`` the first touch fails
(the rule before the field existed).

The cut-off is Basilisk's ``ReactionWheelStateEffector`` rule (``ConfigureRWRequests``, speed
saturation): when the effector reads a command, a wheel with ``|Omega| >= Omega_max`` whose
commanded torque has the sign of its speed (``Omega * u >= 0``) gets no torque for that tick.
"""

from __future__ import annotations

import numpy as np


class WheelHold:
    """Since when each wheel of each copy has been at its limit (NaN: it is not).

    Args:
        n: Copies.
        n_wheels: Wheels per copy.
        hold_s: [s] ``episode.failure.wheel_speed_limit.hold``.
    """

    def __init__(self, n: int, n_wheels: int, hold_s: float):
        self.hold_s = float(hold_s)
        self.since_s = np.full((n, n_wheels), np.nan)

    def clear(self, index: np.ndarray) -> None:
        """Forget the copies in ``index`` (a reset, a ``set_state``)."""
        self.since_s[index] = np.nan

    def check(self, speeds: np.ndarray, limit: np.ndarray, t_s: np.ndarray,
              alive: np.ndarray) -> np.ndarray:
        """One failure check at ``t_s`` (per copy) of ``speeds`` (n, W) against ``limit`` (W,):
        the copies (among ``alive``) whose wheel has now been held long enough."""
        at = np.abs(speeds) >= limit
        since = np.where(at, np.where(np.isnan(self.since_s), t_s[:, None], self.since_s), np.nan)
        self.since_s = np.where(alive[:, None], since, self.since_s)
        return alive & np.any(at & (t_s[:, None] - since >= self.hold_s), axis=-1)

    def first(self, i: int, speeds: np.ndarray, limit: np.ndarray, t_s: np.ndarray) -> int:
        """Copy ``i``'s checks at the times ``t_s`` (k,) of the samples ``speeds`` (k, W), in
        order: the index of the first that fails the rule (-1 if none). The clock is left
        where the last sample (or the failing one) put it."""
        since = self.since_s[i]
        for k in range(len(t_s)):
            at = np.abs(speeds[k]) >= limit
            since = np.where(at, np.where(np.isnan(since), t_s[k], since), np.nan)
            if np.any(at & (t_s[k] - since >= self.hold_s)):
                self.since_s[i] = since
                return k
        self.since_s[i] = since
        return -1


def cut_off(u: np.ndarray, speeds: np.ndarray, limit: np.ndarray) -> np.ndarray:
    """[N*m] Wheel torques ``u`` after the motor's cut-off at the speed limit (module doc)."""
    return np.where((np.abs(speeds) >= limit) & (speeds * u >= 0.0), 0.0, u)


__all__ = ["WheelHold", "cut_off"]
