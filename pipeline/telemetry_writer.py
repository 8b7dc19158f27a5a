"""Twin state -> telemetry records in the mission's own column names and units.

This is what the host bus computer would report, computed from the twin's true state the way
the sensors and the EPS would: the attitude as 3-2-1 Euler angles of [BN], the battery as a
terminal voltage ``V = OCV(soc) + dir * |I| * R_internal`` with ``|I| = |P| / V_nominal`` and
``dir = +1`` charging / ``-1`` discharging, wheel speeds in the column's unit, and so on. Every
value is converted from SI with the same factors the bundle's translator uses (resolved with
unyt), so translating a record gives back the twin's own observation.

``pipeline telemetry MISSION --out FILE`` writes a file from a seeded twin rollout (``.csv``
with ``NAME [unit]`` headers, or JSON lines with a ``units`` header per record).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from flight_bundle.records import write_csv
from flight_bundle.translator import UNITS_KEY, rpy_from_dcm
from schemas.errors import StageError
from schemas.telemetry import TranslatorConfig

if TYPE_CHECKING:
    from schemas.mission import MissionConfig
    from twin.state import SatState


def state_signals(state: SatState, mission: MissionConfig) -> dict[str, float]:
    """[SI] Every telemetry signal (``wheel_speed[1]``, ``battery_voltage``...) of a twin state."""
    cfg: TranslatorConfig = mission.translator_config
    BN = np.asarray(state.BN, dtype=float)
    soc = float(state.battery_charge_J) / cfg.battery_capacity_J
    power = float(state.battery_power_W)
    current = abs(power) / mission.battery.nominal_voltage
    direction = 1.0 if power > 0 else -1.0
    ocv = float(np.interp(soc, cfg.battery_soc, cfg.battery_ocv_V))
    out: dict[str, float] = {
        "time": float(state.sim_time_s),
        "battery_voltage": ocv + direction * current * cfg.battery_internal_resistance_ohm,
        "battery_current": current,
        "battery_current_direction": direction,
        "battery_charge": float(state.battery_charge_J),
        "eclipse": 1.0 if state.eclipse else 0.0,
    }
    vectors = {
        "attitude_rpy": rpy_from_dcm(BN),
        "sigma_BN": state.sigma_BN,
        "omega_BN_B": state.omega_BN_B,
        "r_BN_N": state.r_BN_N,
        "v_BN_N": state.v_BN_N,
        # A sun sensor reads the zero vector in umbra, as the twin's sun_B observation does.
        "sun_B": np.zeros(3) if state.eclipse else state.sun_B,
        "wheel_speed": state.wheel_speeds,
    }
    for name, values in vectors.items():
        for i, v in enumerate(np.asarray(values, dtype=float).reshape(-1)):
            out[f"{name}[{i}]"] = float(v)
    return out


def telemetry_record(state: SatState, mission: MissionConfig) -> dict[str, float]:
    """One record: each configured column's value in the column's own unit."""
    signals = state_signals(state, mission)
    record = {}
    for col in mission.translator_config.columns:
        if col.signal not in signals:
            raise StageError(f"telemetry: column {col.column!r}: no twin signal {col.signal!r}")
        record[col.column] = signals[col.signal] / col.si_factor
    return record


def units_of(mission: MissionConfig) -> dict[str, str]:
    return {c.column: c.unit for c in mission.translator_config.columns}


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
    records = [telemetry_record(env.unwrapped.state, mission)]
    n_actions = len(mission.action_spec.actions)
    stopped = None
    while True:
        action = policy.act(obs) if policy is not None else int(rng.integers(n_actions))
        obs, _, terminated, truncated, info = env.step(action)
        records.append(telemetry_record(env.unwrapped.state, mission))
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
