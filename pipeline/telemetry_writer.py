"""Twin state -> telemetry records in the mission's own column names and units.

This is what the host bus computer would report, computed from the twin's true state the way
the sensors and the EPS would: the attitude as 3-2-1 Euler angles of [BN] or the quaternion in
the mission's convention, the battery as a terminal voltage ``V = OCV(soc) + dir * |I| *
R_internal`` with ``|P| = V |I|``, ``dir = +1`` charging / ``-1`` discharging (or a signed
current) and a charging current held within the charger's CC-CV limits
(:func:`twin.physics.battery.terminal_current_A`, so ``V`` stays at or below the charge
voltage), wheel speeds in the column's unit, and so on. Every conversion of the mission file is
inverted: SI -> the column's unit, then its scale and offset, its integer encoding (raw counts,
two's complement written unsigned), its state codes, its sensor mounting and its clock. The
factors are the bundle translator's own (resolved with unyt), so translating a record gives
back the twin's own observation within the columns' precision.

``pipeline telemetry MISSION --out FILE`` writes a file from a seeded twin rollout (``.csv``
with ``NAME [unit]`` headers, or JSON lines with a ``units`` header per record).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from flight_bundle.conversions import GPS_WEEK_S, Decoding, state_table
from flight_bundle.records import write_csv
from flight_bundle.translator import UNITS_KEY, rpy_from_dcm
from schemas.errors import StageError
from schemas.telemetry import STATE_VALUES, TranslatorColumn, TranslatorConfig
from twin.physics.battery import terminal_current_A

if TYPE_CHECKING:
    from schemas.mission import MissionConfig
    from twin.state import SatState


def state_signals(state: SatState, mission: MissionConfig,
                  cfg: TranslatorConfig | None = None, resistance_scale: float = 1.0,
                  capacity_J: float | None = None) -> dict[str, float]:
    """[SI] Every telemetry signal (``wheel_speed[1]``, ``battery_voltage``...) of a twin state,
    in the sensor frames the mission's mountings declare and the clock it counts;
    ``resistance_scale`` and ``capacity_J`` are the drawn battery's
    (``uncertainty.battery_resistance`` and ``battery_capacity``): the cell's voltage follows
    its true state of charge, a gauge's ``battery_soc`` counts against the declared capacity."""
    cfg = mission.translator_config if cfg is None else cfg
    BN = np.asarray(state.BN, dtype=float)
    soc = float(state.battery_charge_J) / cfg.battery_capacity_J
    power = float(state.battery_power_W)
    direction = 1.0 if power > 0 else -1.0
    true_soc = soc if capacity_J is None else float(state.battery_charge_J) / capacity_J
    ocv = float(np.interp(true_soc, cfg.battery_soc, cfg.battery_ocv_V))
    b = mission.battery
    current, voltage = (float(x) for x in terminal_current_A(
        power, ocv, cfg.battery_internal_resistance_ohm * resistance_scale, b.charge_voltage_V,
        b.charge_current_A))
    sign = next((c.sign for c in cfg.columns if c.signal == "battery_current" and c.sign), 0.0)
    out: dict[str, float] = {
        "time": float(state.sim_time_s),
        "battery_voltage": voltage,
        # a signed current column: + when the declared direction (charging or discharging) flows
        "battery_current": sign * direction * current if sign else current,
        "battery_current_direction": direction,
        "battery_charge": float(state.battery_charge_J),
        "battery_soc": soc,
        "battery_charge_remaining": float(state.battery_charge_J) / mission.battery.nominal_voltage,
        "eclipse": 1.0 if state.eclipse else 0.0,
    }
    if cfg.clock is not None:
        out.update(_clock_reading(state, mission, cfg))
    vectors = {
        "attitude_rpy": rpy_from_dcm(BN),
        "sigma_BN": state.sigma_BN,
        "omega_BN_B": _sensor(cfg, "gyro", state.omega_BN_B),
        "r_BN_N": state.r_BN_N,
        "v_BN_N": state.v_BN_N,
        # A sun sensor reads the zero vector in umbra, as the twin's sun_B observation does.
        "sun_B": _sensor(cfg, "sun_sensor", np.zeros(3) if state.eclipse else state.sun_B),
        "wheel_speed": _sensor(cfg, "wheels", state.wheel_speeds),
        "B_B": _sensor(cfg, "magnetometer", state.B_B),
    }
    if cfg.quaternion is not None:
        vectors["quaternion"] = _reported_quaternion(state.sigma_BN, cfg)
    for name, values in vectors.items():
        for i, v in enumerate(np.asarray(values, dtype=float).reshape(-1)):
            out[f"{name}[{i}]"] = float(v)
    return out


def _sensor(cfg: TranslatorConfig, group: str, body: np.ndarray) -> np.ndarray:
    """A body-frame vector as the mounted sensor reads it (the inverse of its mounting)."""
    m = cfg.mounting.get(group)
    body = np.asarray(body, dtype=float)
    if m is None:
        return body
    n = int(round(len(m) ** 0.5))
    return np.linalg.solve(np.asarray(m, dtype=float).reshape(n, n), body)


def _reported_quaternion(sigma_BN: np.ndarray, cfg: TranslatorConfig) -> np.ndarray:
    """The components the ADCS reports for [BN] under the mission's convention: the inverse
    of the ground-resolved map (orthogonal, so its transpose), scalar made non-negative for
    a vector-only quaternion (whose scalar is rebuilt non-negative)."""
    assert cfg.quaternion is not None
    sigma = np.asarray(sigma_BN, dtype=float)
    s2 = float(sigma @ sigma)
    beta = np.concatenate([[(1.0 - s2) / (1.0 + s2)], 2.0 * sigma / (1.0 + s2)])
    A = np.asarray(cfg.quaternion.matrix, dtype=float).reshape(4, 4)
    c = A.T @ beta
    if cfg.quaternion.order == "vector_only":
        return (c if c[3] >= 0 else -c)[:3]
    return c


def _clock_reading(state: SatState, mission: MissionConfig, cfg: TranslatorConfig) -> dict[str, float]:
    """[s] The clock's counter at the state's instant (and the GPS week when one is fed)."""
    assert cfg.clock is not None
    mission_s = (state.epoch - mission.orbit.epoch_utc).total_seconds() + float(state.sim_time_s)
    counter = mission_s - cfg.clock.offset_s
    if any(c.signal == "gps_week" for c in cfg.columns):
        week = float(np.floor(counter / GPS_WEEK_S))
        return {"time": counter - week * GPS_WEEK_S, "gps_week": week}
    return {"time": counter}


def telemetry_record(state: SatState, mission: MissionConfig,
                     cfg: TranslatorConfig | None = None, errors: dict[str, float] | None = None,
                     resistance_scale: float = 1.0, capacity_J: float | None = None) -> dict[str, float]:
    """One record: each configured column's value as the bus computer writes it (its unit,
    then the inverse of its scale and offset, its integer encoding or its state code).

    Args:
        errors: [SI] Column -> the sensor's error on this reading (bias plus noise,
            :class:`twin.sensors.SensorModel`), added to the column's true value.
        resistance_scale: The drawn battery's internal resistance over the declared one.
        capacity_J: [J] The drawn battery's capacity (default: the declared one).
    """
    cfg = mission.translator_config if cfg is None else cfg
    signals = state_signals(state, mission, cfg, resistance_scale, capacity_J)
    errors = errors or {}
    record = {}
    for col in cfg.columns:
        record[col.column] = _raw(col, signals, mission, errors.get(col.column, 0.0))
    return record


def _raw(col: TranslatorColumn, signals: dict[str, float], mission: MissionConfig,
         error: float = 0.0) -> float:
    if col.signal == "validity":
        return _code(col, 1.0)
    if col.signal == "housekeeping":
        simulated = mission.telemetry.columns[col.column].simulated
        if simulated is None:
            raise StageError(f"telemetry: column {col.column!r}: the twin does not model this "
                             "housekeeping value; give the column a simulated value (\"20 degC\")")
        from schemas.quantity import parse_quantity

        si = parse_quantity(simulated, col.quantity)
    elif col.signal not in signals:
        raise StageError(f"telemetry: column {col.column!r}: no twin signal {col.signal!r}")
    else:
        si = signals[col.signal]
    if col.states or col.threshold is not None:
        return _code(col, si)
    si = si + error
    if col.signal == "battery_current" and not col.sign:
        si = abs(si)  # a magnitude reads no negative current, noise or not
    value = (si - col.si_offset) / col.si_factor
    if col.scale != 1.0 or col.offset != 0.0:
        value = (value - col.offset) / col.scale
    decoding = Decoding.of(col.decode)
    return float(decoding.encode(value)) if decoding is not None else value


def _code(col: TranslatorColumn, value: float) -> float:
    """The raw code a state-coded column writes for ``value`` (+1 charging, 1.0 eclipse...)."""
    if col.threshold is not None:
        values = STATE_VALUES[col.signal.split("[")[0]]
        return col.threshold if values[col.above] == value else col.threshold - 1.0
    if not col.states:  # an unmapped flag: the value itself (1 valid)
        return value
    for code, v in state_table(col).items():
        if v == value:
            return code
    raise StageError(f"telemetry: column {col.column!r}: no state code for {value:g}")


def units_of(mission: MissionConfig) -> dict[str, str]:
    """Column -> unit for the header (raw counts and codes have none)."""
    return {c.column: c.unit for c in mission.translator_config.columns if not c.raw}


def rollout_records(
    mission: MissionConfig, seed: int, duration_s: float, policy: Any = None
) -> list[dict[str, float]]:
    """Records of a seeded twin episode: one at reset, then one per decision step (see
    :func:`rollout`, which also says why an episode ended before ``duration_s``)."""
    return rollout(mission, seed, duration_s, policy)[0]


def rollout(
    mission: MissionConfig, seed: int, duration_s: float, policy: Any = None
) -> tuple[list[dict[str, float]], str | None]:
    """Records of a seeded twin episode, and why it stopped before ``duration_s`` (None when
    it ran the whole duration): the twin ends an episode at a failure.

    Args:
        mission: The mission.
        seed: Seed of the episode (and of the random actions when no policy is given).
        duration_s: [s] Episode length.
        policy: An object with ``act(obs) -> int`` (e.g. a bundle's numpy policy), or None
            for uniformly random actions.
    """
    from twin import make_env

    env = make_env(mission, seed=seed, duration_s=duration_s)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    cfg = mission.translator_config
    core = env.unwrapped.core

    def record() -> dict[str, float]:
        # the columns carry the errors the twin's observation of this state had
        errors = (core.sensors.column_errors(core.sensor_errors[0])
                  if core.sensors is not None else None)
        pert = getattr(core.engine, "perturbation", None)
        if pert is None:
            return telemetry_record(env.unwrapped.state, mission, cfg, errors)
        return telemetry_record(env.unwrapped.state, mission, cfg, errors,
                                float(pert.resistance_scale[0]), float(pert.capacity_J[0]))

    records = [record()]
    n_actions = len(mission.action_spec.actions)
    stopped = None
    from flight_bundle.lstm import carried_state

    carried = carried_state(policy)  # a recurrent policy carries its state, as onboard
    while True:
        if carried is not None:
            action = int(np.argmax(carried.probs(obs)))
        else:
            action = policy.act(obs) if policy is not None else int(rng.integers(n_actions))
        obs, _, terminated, truncated, info = env.step(action)
        records.append(record())
        if terminated:
            t = getattr(env.unwrapped.state, "sim_time_s", None)
            when = f"at t = {t:.0f} s of {duration_s:.0f} s" if t is not None else f"after {len(records)} records"
            stopped = (f"the spacecraft failed {when} ({info.get('failure')}) under "
                       f"{'the policy' if policy is not None else 'random actions'}: the twin ends an "
                       "episode at a failure (fly a bundle's policy with --bundle, or another --seed)")
        if terminated or truncated:
            break
    env.close()
    return records, stopped


def write_telemetry(path: Path, mission: MissionConfig, records: list[dict[str, float]]) -> Path:
    """Write records as CSV (``.csv``) or JSON lines (anything else), units in the header."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    units = units_of(mission)
    columns = [c.column for c in mission.translator_config.columns]
    if path.suffix.lower() == ".csv":
        write_csv(path, columns, units, records)
        return path
    with path.open("w", encoding="utf-8") as fh:
        for rec in records:
            fh.write(json.dumps({**rec, UNITS_KEY: units}) + "\n")
    return path
