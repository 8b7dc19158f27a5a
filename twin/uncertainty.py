"""Randomised physics: the ``uncertainty:`` section drawn per copy at every reset.

:class:`Perturbation` holds the drawn spacecraft of every copy as arrays (SI) that the engines
read in place of the plant's nominal values: inertia, constant disturbance torque, residual
dipole, panel gains (with their degradation over the episode), battery capacity and internal
resistance, and which wheels and rods still work. An engine draws its copies' spacecraft at the
end of its ``reset`` from the copy's own generator (:meth:`Perturbation.draw`), so a seeded
episode flies the same spacecraft every time and an empty section draws nothing.

Faults act at decision-interval boundaries: a fault drawn at time ``t`` takes effect at the start
of the first interval that begins at or after ``t`` (:meth:`Perturbation.due_faults`). A stopped
wheel seizes: its speed is held at zero from then on and the momentum it held passes to the body
(:meth:`Perturbation.seize`); a failed rod produces no dipole.

Sensor errors (the section's ``sensors:``) act on the observation: :mod:`twin.sensors`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from schemas.mission import MissionConfig
from twin.plant import Plant

#: Smallest drawn scale of a positive quantity (capacity, inertia): a draw below it is raised
#: to it, so a wide normal cannot give a spacecraft of zero or negative size.
MIN_SCALE = 1e-3


def _scaled_inertia(J: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """[kg*m**2] Principal moments with the mass's second moments ``S_k = integral(x_k^2 dm)``
    scaled per body axis (``J_x = S_y + S_z``, ...): any positive scales give a physical
    tensor (each moment at most the sum of the other two), as a scale on each moment would not
    for a slender body."""
    S = 0.5 * np.sum(J) - J
    S = np.maximum(S, 0.0) * scale
    return np.sum(S) - S


class Perturbation:
    """The drawn spacecraft of ``n`` copies (see the module docstring).

    Attributes:
        inertia: [kg*m**2] Principal moments per copy, shape (n, 3) (``uncertainty.inertia``
            scales the second moments of the mass along each body axis).
        constant_torque: [N*m] Constant disturbance torque per copy, shape (n, 3).
        residual_dipole: [A*m**2] Residual dipole per copy, shape (n, 3).
        panel_gain0: [m**2] Area times efficiency per copy and panel at episode start, (n, P).
        degradation: [1/s] Loss rate of panel output per copy, shape (n,).
        capacity_J: [J] Battery capacity per copy, shape (n,).
        resistance_scale: Scale on the internal resistance per copy, shape (n,).
        wheel_live: 1.0 for a working wheel, 0.0 for a stopped one, shape (n, W).
        rod_live: 1.0 for a working rod, 0.0 for a failed one, shape (n, M).
        wheel_fault_s: [s] When a wheel stops per copy (inf: never), shape (n,).
        wheel_fault: Which wheel stops, shape (n,).
        rod_fault_s: [s] When a rod fails per copy (inf: never), shape (n,).
        rod_fault: Which rod fails, shape (n,).
    """

    def __init__(self, mission: MissionConfig, plant: Plant, n: int):
        self.mission = mission
        self.plant = plant
        self.n = n
        self.config = mission.uncertainty
        p = plant
        self.inertia = np.tile(p.inertia, (n, 1))
        self.constant_torque = np.tile(p.constant_torque, (n, 1))
        self.residual_dipole = np.tile(p.residual_dipole, (n, 1))
        self.panel_gain0 = np.tile(p.panel_gain, (n, 1))
        self.degradation = np.zeros(n)
        self.capacity_J = np.full(n, p.capacity_J)
        self.resistance_scale = np.ones(n)
        self.wheel_live = np.ones((n, p.n_wheels))
        self.rod_live = np.ones((n, len(p.rod_max)))
        self.wheel_fault_s = np.full(n, np.inf)
        self.wheel_fault = np.zeros(n, dtype=np.int64)
        self.rod_fault_s = np.full(n, np.inf)
        self.rod_fault = np.zeros(n, dtype=np.int64)
        self._efficiency = np.array([sp.efficiency for sp in mission.solar_panels])
        self._area = np.array([sp.area for sp in mission.solar_panels])

    @classmethod
    def of(cls, mission: MissionConfig, plant: Plant, n: int) -> Perturbation | None:
        """The perturbation of a mission with uncertain physics, None when there is none."""
        if mission.uncertainty.physics_empty:
            return None
        return cls(mission, plant, n)

    # ------------------------------------------------------------------------------- drawing
    def draw(self, index: np.ndarray, rngs: Sequence[np.random.Generator]) -> None:
        """Draw the spacecraft of the copies in ``index``, copy ``index[j]`` from ``rngs[j]``,
        in a fixed order (each entry of the section draws the same numbers every time)."""
        u, p = self.config, self.plant
        for j, i in enumerate(np.asarray(index, dtype=int)):
            rng = rngs[j]
            eff = self._efficiency
            if u.panel_efficiency is not None:
                eff = np.clip(eff * np.maximum(u.panel_efficiency.sample(rng, len(eff)), 0.0),
                              0.0, 1.0)
            self.panel_gain0[i] = self._area * eff
            self.degradation[i] = (max(float(u.panel_degradation.sample(rng)), 0.0)
                                   if u.panel_degradation is not None else 0.0)
            self.capacity_J[i] = p.capacity_J * (
                max(float(u.battery_capacity.sample(rng)), MIN_SCALE)
                if u.battery_capacity is not None else 1.0)
            self.resistance_scale[i] = (max(float(u.battery_resistance.sample(rng)), 0.0)
                                        if u.battery_resistance is not None else 1.0)
            if u.inertia is not None:
                self.inertia[i] = _scaled_inertia(p.inertia, np.maximum(u.inertia.sample(rng, 3),
                                                                        MIN_SCALE))
            self.residual_dipole[i] = p.residual_dipole + (
                u.residual_dipole.sample(rng, 3) if u.residual_dipole is not None else 0.0)
            self.constant_torque[i] = p.constant_torque * (
                max(float(u.disturbance_torque.sample(rng)), 0.0)
                if u.disturbance_torque is not None else 1.0)
            self.wheel_live[i] = 1.0
            self.rod_live[i] = 1.0
            self.wheel_fault_s[i], self.wheel_fault[i] = self._fault(
                rng, u.faults.wheel_stops, [w.name for w in self.mission.reaction_wheels],
                None if u.faults.wheel_stops is None else u.faults.wheel_stops.wheel)
            self.rod_fault_s[i], self.rod_fault[i] = self._fault(
                rng, u.faults.rod_fails, [m.name for m in self.mission.magnetorquers],
                None if u.faults.rod_fails is None else u.faults.rod_fails.rod)

    @staticmethod
    def _fault(rng: np.random.Generator, fault, names: list[str], name: str | None) -> tuple[float, int]:
        """``(time [s], which)`` of one fault (``inf`` when it does not happen); draws the
        chance, the time and the unit every time, so the sequence does not depend on them."""
        if fault is None or not names:
            return np.inf, 0
        happens = rng.uniform() < fault.probability
        when = fault.at if fault.at is not None else rng.uniform(0.0, fault.within)
        which = names.index(name) if name is not None else int(rng.integers(len(names)))
        return (float(when) if happens else np.inf), which

    # ------------------------------------------------------------------------------- reading
    def panel_gain(self, t_s: np.ndarray) -> np.ndarray:
        """[m**2] Each copy's panel gains at episode time ``t_s``, shape (n, P)."""
        factor = np.maximum(1.0 - self.degradation * t_s, 0.0)
        return self.panel_gain0 * factor[:, None]

    def due_faults(self, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The copies whose wheel, and whose rod, fails at an interval starting at ``t_s``
        (each fault fires once); marks them failed in ``wheel_live`` / ``rod_live``."""
        wheel = np.flatnonzero((self.wheel_fault_s <= t_s)
                               & (self.wheel_live[np.arange(self.n), self.wheel_fault] > 0.0))
        rod = np.flatnonzero((self.rod_fault_s <= t_s) & (self.rod_live.shape[1] > 0))
        if len(rod):
            rod = rod[self.rod_live[rod, self.rod_fault[rod]] > 0.0]
        self.wheel_live[wheel, self.wheel_fault[wheel]] = 0.0
        if len(rod):
            self.rod_live[rod, self.rod_fault[rod]] = 0.0
        return wheel, rod

    def seize(self, omega_B: np.ndarray, wheel_speeds: np.ndarray, copies: np.ndarray) -> None:
        """Stop the failed wheel of each copy in ``copies`` in place: the momentum it held
        relative to the body passes to the body (``J omega`` gains ``Js Omega g``)."""
        p = self.plant
        for i in copies:
            w = self.wheel_fault[i]
            h = p.wheel_Js[w] * wheel_speeds[i, w] * p.wheel_axes[w]
            omega_B[i] = omega_B[i] + h / self.inertia[i]
            wheel_speeds[i, w] = 0.0

    def mission_of(self, i: int) -> MissionConfig:
        """Copy ``i``'s drawn spacecraft as a mission file at episode start (for an engine that
        builds its simulation from one, :mod:`twin.engines.basilisk`); not re-validated."""
        m = self.mission
        gain = self.panel_gain0[i]
        panels = tuple(sp.model_copy(update={"efficiency": float(g / sp.area)})
                       for sp, g in zip(m.solar_panels, gain, strict=True))
        bus = m.spacecraft.model_copy(update={
            "inertia": tuple(float(x) for x in self.inertia[i]),
            "residual_dipole_B": tuple(float(x) for x in self.residual_dipole[i])})
        battery = m.battery.model_copy(update={
            "capacity": float(self.capacity_J[i]),
            "internal_resistance": float(m.battery.internal_resistance * self.resistance_scale[i])})
        disturbances = m.disturbances.model_copy(update={
            "constant_torque_B": tuple(float(x) for x in self.constant_torque[i])})
        return m.model_copy(update={"solar_panels": panels, "spacecraft": bus,
                                    "battery": battery, "disturbances": disturbances})


__all__ = ["Perturbation"]
