"""The rule-based policy onboard: the operator's rule, numpy alone, read from the observation.

:func:`decide` is the rule itself, on the battery's charge, the wheels' momentum level, the
lighting and the previous action; the twin's ``RuleBasedPolicy`` calls it with the true state,
:class:`RulePolicy` with what the observation says (``train.algorithm: rule_based`` flies it
through the same bundle as a trained policy). The thresholds are a
:class:`~schemas.bundle.RuleThresholds`.

The previous action gives the twin's rule its hysteresis (charge on to ``charge_until``, dump
on to ``desat_until``). The observation does not carry it, so :class:`RulePolicy` (what flies,
and what the validate stage scores) reads every observation as if the previous action were a
drift: a rule without memory, a function of the observation like every trained policy.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from schemas.bundle import RuleMeta, RuleThresholds, holds


def decide(
    rule: RuleThresholds, soc: np.ndarray, wheels: np.ndarray, sunlit: np.ndarray, previous: np.ndarray
) -> np.ndarray:
    """The rule's action per row.

    Args:
        rule: Thresholds and action indices.
        soc: Battery charge fraction ``[N]``.
        wheels: Momentum level ``[N]`` (per the smallest wheel's capacity).
        sunlit: ``[N]`` bool.
        previous: The previous action's index ``[N]``.
    """
    critical = wheels > rule.wheels_critical
    desat_on = critical | (
        sunlit
        & ((wheels > rule.wheels_high)
           | ((previous == rule.desaturate) & (wheels > rule.desat_until)))
    )
    if rule.battery_critical is not None:
        desat_on &= critical | ~(sunlit & (soc < rule.battery_critical))
    charge_on = sunlit & (
        (soc < rule.battery_low) | ((previous == rule.charge) & (soc < rule.charge_until))
    )
    idle = np.full(len(soc), rule.drift, dtype=np.int64)
    if rule.payload is not None:
        run = soc > rule.payload_min_battery
        if rule.payload_eclipse == "never":
            run &= sunlit
        elif rule.payload_eclipse == "reserve":
            run &= sunlit | (soc - rule.payload_reserve > rule.payload_min_battery)
        idle[run] = rule.payload
    return np.where(desat_on, rule.desaturate, np.where(charge_on, rule.charge, idle))


class RulePolicy:
    """:func:`decide` on normalised observations.

    Args:
        rule: The rule.
        observation_names: The observation's component names, in order.
        n_actions: Number of actions.
        arrays: The arrays ``rule`` names (body inertia, wheel momentum).

    Raises:
        ValueError: a component or an array the rule reads is missing, or of the wrong shape.
    """

    def __init__(self, rule: RuleMeta, observation_names: tuple[str, ...], n_actions: int,
                 arrays: Mapping[str, np.ndarray]):
        self.rule = rule
        self.n_actions = n_actions
        names = list(observation_names)
        self._names = names
        wanted = [rule.battery, *rule.omega, *rule.wheels]
        missing = [n for n in wanted if n not in names]
        if missing:
            raise ValueError(f"rule: observation component(s) {missing} missing; has {names}")
        self._battery = names.index(rule.battery)
        self._omega = np.array([names.index(n) for n in rule.omega])
        self._wheels = np.array([names.index(n) for n in rule.wheels])
        for key, shape in ((rule.body_inertia, (3,)), (rule.wheel_momentum, (len(rule.wheels), 3))):
            if key not in arrays or np.shape(arrays[key]) != shape:
                got = np.shape(arrays[key]) if key in arrays else "none"
                raise ValueError(f"rule: expected an array {key!r} of shape {shape}, got {got}")
        self._inertia = np.asarray(arrays[rule.body_inertia], dtype=np.float64)
        self._wheel_momentum = np.asarray(arrays[rule.wheel_momentum], dtype=np.float64)
        sun = rule.sunlit
        missing = [n for n in sun.components if n not in names]
        if missing:
            raise ValueError(f"rule: sunlit: observation component(s) {missing} missing")
        self._sun = np.array([names.index(n) for n in sun.components])

    def inputs(self, obs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(soc, wheel momentum level, sunlit)`` per row of normalised observations."""
        x = np.asarray(obs, dtype=np.float64).reshape(-1, len(self._names))
        h = self._inertia * x[:, self._omega] + x[:, self._wheels] @ self._wheel_momentum
        level = np.sqrt(np.einsum("ij,ij->i", h, h)) / self.rule.wheel_capacity
        return x[:, self._battery], level, holds(x, self._sun, self.rule.sunlit)

    def choose(self, obs: np.ndarray, previous: np.ndarray | int | None = None) -> np.ndarray:
        """Action indices ``[N]``; ``previous`` (default: drift) gives the hysteresis."""
        soc, level, sunlit = self.inputs(obs)
        prev = np.broadcast_to(
            np.asarray(self.rule.thresholds.drift if previous is None else previous, dtype=np.int64),
            soc.shape,
        )
        return decide(self.rule.thresholds, soc, level, sunlit, prev)

    def probs(self, obs: np.ndarray) -> np.ndarray:
        """One-hot ``[..., n_actions]`` of the rule's choice (previous action: drift)."""
        x = np.asarray(obs, dtype=np.float64)
        a = self.choose(x.reshape(-1, x.shape[-1]))
        out = np.zeros((len(a), self.n_actions))
        out[np.arange(len(a)), a] = 1.0
        return out.reshape(*x.shape[:-1], self.n_actions)
