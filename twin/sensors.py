"""Sensor errors: each telemetry column's bias and noise, acting on the observation as on orbit.

The mission's ``uncertainty.sensors`` names telemetry columns. :class:`SensorModel` draws each
column's bias once per episode and its noise at every reading, as an error on the column's value
in SI (``errors``), and maps those errors onto the observation features the onboard translator
derives from the column (``apply``): a gyro column's error onto ``omega_BN_B`` through the gyro's
mounting, a wheel column's onto ``wheel_speed_fraction``, the battery columns' through the
translator's own open-circuit-voltage inversion onto ``battery_charge_fraction``, and so on.
``pipeline telemetry`` writes the same errors into the columns (:mod:`pipeline.telemetry_writer`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from schemas.errors import ConfigError, Problem
from schemas.mission import MissionConfig
from schemas.uncertainty import sensor_errors
from twin.observation import _orbit_phase
from twin.physics.attitude import dcm_to_mrp, dcm_to_rpy
from twin.physics.battery import terminal_current_A
from twin.plant import Plant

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
            if signal in ("sigma_BN", "quaternion") and {"sigma_BN", "BN"} & features:
                problems.append(Problem("uncertainty.sensors", name,
                                        f"the twin applies attitude errors to attitude_rpy columns "
                                        f"only, not yet to {signal!r} columns; leave this column "
                                        "out or give the errors as roll, pitch and yaw"))
                continue
            cols.append(_Column(name, signal, index, noise, bias))
        if problems:
            raise ConfigError(problems)
        self.columns = tuple(cols)
        self.noise = np.array([c.noise for c in cols])
        self.bias = np.zeros((n, len(cols)))
        self._any_noise = bool(np.any(self.noise > 0.0))
        self._n_w = n_w
        self._spec = spec = mission.observation_spec
        self._features = {comp.feature for comp in spec.components}
        self._slices = {f: spec.feature_slice(f) for f in self._features}
        cfg = mission.translator_config
        self._mount = {g: np.asarray(m, dtype=float).reshape(int(round(len(m) ** 0.5)), -1)
                       for g, m in cfg.mounting.items()}
        self._soc = np.asarray(cfg.battery_soc, dtype=float)
        self._ocv = np.asarray(cfg.battery_ocv_V, dtype=float)
        self._R = cfg.battery_internal_resistance_ohm
        self._cap = cfg.battery_capacity_J
        self._v_nom = mission.battery.nominal_voltage
        self._v_cv = mission.battery.charge_voltage_V
        self._i_cc = mission.battery.charge_current_A
        sources = {c.signal.split("[")[0] for c in cfg.columns}
        # the translator's order of preference (flight_bundle.translator.feature_sources)
        voltage = {"battery_voltage", "battery_current"} <= sources
        self._battery_source = next(
            (s for s in ("battery_soc", "battery_charge_remaining", "battery_voltage",
                         "battery_charge")
             if s in sources and (s != "battery_voltage" or voltage)), "")
        self._attitude_source = next(
            (s for s in ("attitude_rpy", "sigma_BN", "quaternion") if s in sources), "")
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
        out = self.bias[rows]
        if self._any_noise and len(rows):
            k = len(self.columns)
            out = out + self.noise * np.array([rngs[i].standard_normal(k) for i in rows])
        return out

    def column_errors(self, errors_row: np.ndarray) -> dict[str, float]:
        """``column -> error [SI]`` of one copy's row of :meth:`errors` (for telemetry)."""
        return {c.name: float(e) for c, e in zip(self.columns, errors_row, strict=True)}

    def apply(self, raw: np.ndarray, batch, rows: np.ndarray, errors: np.ndarray,
              resistance_scale: np.ndarray | None = None,
              capacity_J: np.ndarray | None = None) -> None:
        """Add the column ``errors`` of ``rows`` to the raw SI features ``raw`` in place, as
        the translator derives each feature from its columns; ``resistance_scale`` and
        ``capacity_J`` are the drawn spacecraft's (its battery voltage follows the true cell's
        state of charge and resistance, the translator inverts it with the declared ones)."""
        plant, slices = self.plant, self._slices
        by_signal: dict[str, np.ndarray] = {}
        for k, c in enumerate(self.columns):
            width = self._n_w if c.signal == "wheel_speed" else 3
            vec = by_signal.setdefault(c.signal, np.zeros((len(rows), max(width, 1))))
            vec[:, min(c.index, vec.shape[1] - 1)] += errors[:, k]
        names = self._features
        for signal, err in by_signal.items():
            if signal in _DIRECT:
                feature, group = _DIRECT[signal]
                if group in self._mount:  # the sensor's axes -> body axes
                    err = err @ self._mount[group].T
                if feature == "wheel_speed_fraction":
                    err = err / plant.wheel_max_speed
                if feature in names:
                    raw[rows, slices[feature]] += err
        if "battery_charge_fraction" in names and (
                any(s in by_signal for s in _BATTERY)
                or (resistance_scale is not None and np.any(resistance_scale[rows] != 1.0))
                or (capacity_J is not None and np.any(capacity_J[rows] != self._cap))):
            raw[rows, slices["battery_charge_fraction"]] = self._battery(
                batch, rows, by_signal, resistance_scale, capacity_J)[:, None]
        if "attitude_rpy" in by_signal and self._attitude_source == "attitude_rpy" and (
                {"sigma_BN", "BN"} & names):
            C = _dcm_from_rpy(dcm_to_rpy(batch.BN[rows]) + by_signal["attitude_rpy"])
            if "BN" in names:
                raw[rows, slices["BN"]] = C.reshape(-1, 9)
            if "sigma_BN" in names:
                raw[rows, slices["sigma_BN"]] = dcm_to_mrp(C)
        if "orbit_phase" in names and ("r_BN_N" in by_signal or "v_BN_N" in by_signal):
            r = batch.r_N[rows] + by_signal.get("r_BN_N", 0.0)
            v = batch.v_N[rows] + by_signal.get("v_BN_N", 0.0)
            raw[rows, slices["orbit_phase"]] = _orbit_phase(r, v)

    def _battery(self, batch, rows, by_signal, resistance_scale, capacity_J) -> np.ndarray:
        """The charge fraction the translator derives from the erred battery columns (a
        charge or state-of-charge gauge counts against the declared capacity; the cell's
        open-circuit voltage follows its true state of charge)."""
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
        direction = np.where(power > 0.0, 1.0, -1.0)
        scale = resistance_scale[rows] if resistance_scale is not None else 1.0
        true_cap = capacity_J[rows] if capacity_J is not None else self._cap
        ocv = np.interp(charge / true_cap, self._soc, self._ocv)
        # the true cell's current and voltage (CC-CV while charging), as the EPS measures them
        current, V = terminal_current_A(power, ocv, self._R * scale, self._v_cv, self._i_cc)
        V = V + err("battery_voltage")
        if self._signed:
            I_meas = self._signed * direction * current + err("battery_current")
            ocv_est = V - self._signed * I_meas * self._R
        else:
            I_meas = np.abs(current + err("battery_current"))
            ocv_est = V - direction * I_meas * self._R
        return np.interp(ocv_est, self._ocv, self._soc)


def _dcm_from_rpy(rpy: np.ndarray) -> np.ndarray:
    """``[BN] = R1(roll) R2(pitch) R3(yaw)`` of 3-2-1 angles [rad], shape (..., 3, 3)."""
    cr, sr = np.cos(rpy[..., 0]), np.sin(rpy[..., 0])
    cp, sp = np.cos(rpy[..., 1]), np.sin(rpy[..., 1])
    cy, sy = np.cos(rpy[..., 2]), np.sin(rpy[..., 2])
    rows = [cp * cy, cp * sy, -sp,
            sr * sp * cy - cr * sy, sr * sp * sy + cr * cy, sr * cp,
            cr * sp * cy + sr * sy, cr * sp * sy - sr * cy, cr * cp]
    return np.stack(rows, axis=-1).reshape(*rpy.shape[:-1], 3, 3)


__all__ = ["SensorModel"]
