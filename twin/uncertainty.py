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

:class:`SensorModel` draws each telemetry column's bias per episode and its noise per reading,
as an error on the column's value in SI (``errors``), and maps those errors onto the observation
features the translator derives from the column (``apply``), as the bundle would on orbit.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from schemas.errors import ConfigError, Problem
from schemas.mission import MissionConfig
from schemas.uncertainty import sensor_errors
from twin.plant import Plant

#: Smallest drawn scale of a positive quantity (capacity, inertia): a draw below it is raised
#: to it, so a wide normal cannot give a spacecraft of zero or negative size.
MIN_SCALE = 1e-3


class Perturbation:
    """The drawn spacecraft of ``n`` copies (see the module docstring).

    Attributes:
        inertia: [kg*m**2] Principal moments per copy, shape (n, 3).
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
            self.inertia[i] = p.inertia * (np.maximum(u.inertia.sample(rng, 3), MIN_SCALE)
                                           if u.inertia is not None else 1.0)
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


# ----------------------------------------------------------------------------------- sensors
#: Signals whose column error the twin maps onto its observation.
_DIRECT = {"omega_BN_B": ("omega_BN_B", "gyro"), "r_BN_N": ("r_BN_N", None),
           "v_BN_N": ("v_BN_N", None), "sun_B": ("sun_B", "sun_sensor"),
           "wheel_speed": ("wheel_speed_fraction", "wheels")}
_BATTERY = ("battery_voltage", "battery_current", "battery_charge", "battery_soc",
            "battery_charge_remaining")


@dataclass(frozen=True)
class _Column:
    name: str
    signal: str
    index: int
    noise: float
    bias: object  # schemas.uncertainty.Distribution | None


class SensorModel:
    """Bias and noise of the mission's telemetry columns, and their effect on the observation
    (see the module docstring). Built only for a mission whose section names sensors."""

    def __init__(self, mission: MissionConfig, plant: Plant, n: int):
        self.mission = mission
        self.plant = plant
        self.n = n
        n_w = plant.n_wheels
        cols = []
        problems = []
        features = {c.feature for c in mission.observation_spec.components}
        for name, (noise, bias) in sensor_errors(mission).items():
            feeds = mission.telemetry.columns[name].feeds.strip()
            signal, _, rest = feeds.partition("[")
            index = int(rest.rstrip("]")) if rest else 0
            if signal in ("attitude_rpy", "sigma_BN", "quaternion") and {"sigma_BN", "BN"} & features:
                problems.append(Problem("uncertainty.sensors", name,
                                        f"the twin does not apply errors to {signal!r} columns yet "
                                        "(noise on attitude signals); leave this column out"))
                continue
            cols.append(_Column(name, signal, index, noise, bias))
        if problems:
            raise ConfigError(problems)
        self.columns = tuple(cols)
        self.noise = np.array([c.noise for c in cols])
        self.bias = np.zeros((n, len(cols)))
        self._any_noise = bool(np.any(self.noise > 0.0))
        self._n_w = n_w
        self._spec = mission.observation_spec
        cfg = mission.translator_config
        self._mount = {g: np.asarray(m, dtype=float).reshape(int(round(len(m) ** 0.5)), -1)
                       for g, m in cfg.mounting.items()}
        self._soc = np.asarray(cfg.battery_soc, dtype=float)
        self._ocv = np.asarray(cfg.battery_ocv_V, dtype=float)
        self._R = cfg.battery_internal_resistance_ohm
        self._cap = cfg.battery_capacity_J
        self._v_nom = mission.battery.nominal_voltage
        sources = {c.signal.split("[")[0] for c in cfg.columns}
        self._battery_source = next(
            (s for s in ("battery_soc", "battery_charge_remaining", "battery_charge")
             if s in sources), "battery_voltage" if "battery_voltage" in sources else "")
        self._signed = next((c.sign for c in cfg.columns
                             if c.signal == "battery_current" and c.sign), 0.0)

    def draw(self, index: np.ndarray, rngs: Sequence[np.random.Generator]) -> None:
        """Each column's bias for the copies in ``index`` (copy ``index[j]`` from ``rngs[j]``)."""
        for j, i in enumerate(np.asarray(index, dtype=int)):
            for k, c in enumerate(self.columns):
                self.bias[i, k] = float(c.bias.sample(rngs[j])) if c.bias is not None else 0.0

    def errors(self, rows: np.ndarray, rngs: Sequence[np.random.Generator]) -> np.ndarray:
        """[SI] The error on each column's reading for the copies in ``rows``: its bias plus a
        fresh noise draw from the copy's generator, shape (len(rows), columns)."""
        out = self.bias[rows].copy()
        if self._any_noise:
            for j, i in enumerate(rows):
                out[j] += self.noise * rngs[i].standard_normal(len(self.columns))
        return out

    def column_errors(self, errors_row: np.ndarray) -> dict[str, float]:
        """``column -> error [SI]`` of one copy's row of :meth:`errors` (for telemetry)."""
        return {c.name: float(e) for c, e in zip(self.columns, errors_row, strict=True)}

    def apply(self, raw: np.ndarray, batch, rows: np.ndarray, errors: np.ndarray,
              resistance_scale: np.ndarray | None = None) -> None:
        """Add the column ``errors`` of ``rows`` to the raw SI features ``raw`` in place, as
        the translator derives each feature from its columns; ``resistance_scale`` is the
        drawn spacecraft's (its battery voltage drops by the true resistance, the translator
        corrects by the declared one)."""
        spec, plant = self._spec, self.plant
        by_signal: dict[str, np.ndarray] = {}
        for k, c in enumerate(self.columns):
            width = self._n_w if c.signal == "wheel_speed" else 3
            vec = by_signal.setdefault(c.signal, np.zeros((len(rows), max(width, 1))))
            vec[:, min(c.index, vec.shape[1] - 1)] += errors[:, k]
        names = {comp.feature for comp in spec.components}
        for signal, err in by_signal.items():
            if signal in _DIRECT:
                feature, group = _DIRECT[signal]
                if group in self._mount:  # the sensor's axes -> body axes
                    err = err @ self._mount[group].T
                if feature == "wheel_speed_fraction":
                    err = err / plant.wheel_max_speed
                if feature in names:
                    raw[rows, spec.feature_slice(feature)] += err
        if "battery_charge_fraction" in names and (
                any(s in by_signal for s in _BATTERY)
                or (resistance_scale is not None and np.any(resistance_scale[rows] != 1.0))):
            raw[rows, spec.feature_slice("battery_charge_fraction")] = self._battery(
                batch, rows, by_signal, resistance_scale)[:, None]
        if "orbit_phase" in names and ("r_BN_N" in by_signal or "v_BN_N" in by_signal):
            from twin.observation import _orbit_phase

            r = batch.r_N[rows] + by_signal.get("r_BN_N", 0.0)
            v = batch.v_N[rows] + by_signal.get("v_BN_N", 0.0)
            raw[rows, spec.feature_slice("orbit_phase")] = _orbit_phase(r, v)

    def _battery(self, batch, rows, by_signal, resistance_scale) -> np.ndarray:
        """The charge fraction the translator derives from the erred battery columns."""
        def err(name):
            return by_signal[name][:, 0] if name in by_signal else 0.0

        charge = batch.charge_J[rows]
        source = self._battery_source
        if source == "battery_soc":
            return charge / self._cap + err("battery_soc")
        if source == "battery_charge_remaining":
            return (charge / self._v_nom + err("battery_charge_remaining")) * self._v_nom / self._cap
        if source == "battery_charge":
            return (charge + err("battery_charge")) / self._cap
        power = batch.battery_power_W[rows]
        current = np.abs(power) / self._v_nom
        direction = np.where(power > 0.0, 1.0, -1.0)
        scale = resistance_scale[rows] if resistance_scale is not None else 1.0
        ocv = np.interp(charge / self._cap, self._soc, self._ocv)
        V = ocv + direction * current * self._R * scale + err("battery_voltage")
        if self._signed:
            I_meas = self._signed * direction * current + err("battery_current")
            ocv_est = V - self._signed * I_meas * self._R
        else:
            I_meas = np.abs(current + err("battery_current"))
            ocv_est = V - direction * I_meas * self._R
        return np.interp(ocv_est, self._ocv, self._soc)


__all__ = ["Perturbation", "SensorModel"]
