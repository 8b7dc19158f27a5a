"""Baseline policies and their survival statistics.

A policy maps states to actions two ways: ``policy(state: SatState, info) -> int`` for one env,
and ``policy.act_batch(batch: BatchState, plant) -> np.ndarray`` for the batched evaluation.
The rule-based policy reads the true state, as an operator with full telemetry would.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from flight_bundle.rule import decide
from schemas.actions import sunlit_condition
from schemas.bundle import RuleMeta, RuleThresholds
from schemas.mission import MissionConfig
from schemas.orbit import R_EARTH
from schemas.specs import ObservationSpec
from twin.core import TwinCore
from twin.plant import Plant
from twin.state import FAILURES, BatchState, SatState


class Policy:
    """A baseline policy (see the module docstring)."""

    name = "policy"

    def act_batch(self, batch: BatchState, plant: Plant) -> np.ndarray:
        raise NotImplementedError

    def __call__(self, state: SatState, info: dict | None = None) -> int:
        b = BatchState.zeros(1, len(state.wheel_speeds))
        b.BN[0], b.omega_B[0], b.wheel_speeds[0] = state.BN, state.omega_BN_B, state.wheel_speeds
        b.charge_J[0], b.action[0] = state.battery_charge_J, state.action
        b.sunlit[0] = 0.0 if state.eclipse else 1.0
        b.r_N[0], b.v_N[0] = state.r_BN_N, state.v_BN_N
        b.sun_N[0] = state.BN.T @ state.sun_B
        return int(self.act_batch(b, self._plant)[0])

    _plant: Plant


class ConstantPolicy(Policy):
    """Always the same action."""

    def __init__(self, mission: MissionConfig, action_name: str):
        self.index = mission.action_spec.index(action_name)
        self.name = f"always {action_name}"
        self._plant = Plant.from_mission(mission)

    def act_batch(self, batch: BatchState, plant: Plant) -> np.ndarray:
        return np.full(len(batch.t_s), self.index, dtype=np.int64)


def longest_eclipse_s(mission: MissionConfig) -> float:
    """[s] The longest eclipse the orbit can have (Sun in the orbit plane, cylindrical shadow,
    at the semi-major axis): the reserve a payload run in eclipse must keep."""
    el = mission.orbit.keplerian
    a = el["a"]
    half = math.acos(min(1.0, math.sqrt(max(a * a - R_EARTH * R_EARTH, 0.0)) / a))
    return mission.orbit.period_s * half / math.pi


class RuleBasedPolicy(Policy):
    """What an operator would do: desaturate when the wheels are high, charge when the battery
    is low and the spacecraft is sunlit, otherwise drift, or run the first payload action while
    its :class:`~schemas.actions.PayloadMargin` holds (battery above ``min_battery``; in
    eclipse only with the energy for the longest eclipse at the payload's draw to spare).

    "Wheels high" counts the momentum the body carries too, since the wheels must absorb it as
    soon as control resumes, and a slew can put all of it on one wheel: the level is
    ``|J omega + G Js Omega| / min(Js Omega_max)``. Dumping waits for sunlight (it costs power)
    unless the level is critical. Each mode has hysteresis: charging goes on to
    ``charge_until``, dumping to ``desat_until``. With ``battery_critical`` set, a sunlit
    battery below it is charged first unless the wheels are critical (by default dumping comes
    first whenever the wheels are high).
    """

    def __init__(
        self,
        mission: MissionConfig,
        battery_low: float = 0.85,
        charge_until: float = 0.98,
        wheels_high: float = 0.5,
        wheels_critical: float = 0.8,
        desat_until: float = 0.15,
        battery_critical: float | None = None,
    ):
        self.name = "rule-based"
        self._plant = p = Plant.from_mission(mission)
        kinds = [a.kind for a in mission.actions]
        i_drift = kinds.index("drift") if "drift" in kinds else 0
        i_payload = kinds.index("payload") if "payload" in kinds else None
        payload: dict = {}
        if i_payload is not None:
            margin = mission.actions[i_payload].resolved_margin
            draw_W = p.load_base + p.load_adcs + p.load_payload
            reserve_J = draw_W * longest_eclipse_s(mission) / p.eta_discharge
            payload = {
                "payload": i_payload,
                "payload_min_battery": margin.min_battery,
                "payload_eclipse": margin.in_eclipse,
                "payload_reserve": reserve_J / p.capacity_J,
            }
        #: Thresholds and action indices, shared with the onboard rule (``flight_bundle.rule``).
        self.thresholds = RuleThresholds(
            battery_low=battery_low,
            charge_until=charge_until,
            wheels_high=wheels_high,
            wheels_critical=wheels_critical,
            desat_until=desat_until,
            battery_critical=battery_critical,
            drift=i_drift,
            charge=kinds.index("charge") if "charge" in kinds else i_drift,
            desaturate=kinds.index("desaturate") if "desaturate" in kinds else i_drift,
            **payload,
        )
        self.i_drift = i_drift

    def rule_meta(self, obs_spec: ObservationSpec) -> tuple[RuleMeta, dict[str, np.ndarray]]:
        """The rule as the flight bundle runs it on observations of ``obs_spec``, and the arrays
        it names (``policy.npz``).

        Raises:
            ValueError: the observation lacks what the rule reads (battery, body rate, wheels,
                and ``eclipse`` or ``sun_B`` for the lighting).
        """
        p = self._plant
        comps = obs_spec.components
        scale = {c.name: c.scale for c in comps}
        try:
            battery = comps[obs_spec.index("battery_charge_fraction")].name
            omega = tuple(c.name for c in comps[obs_spec.feature_slice("omega_BN_B")])
            wheels = tuple(c.name for c in comps[obs_spec.feature_slice("wheel_speed_fraction")])
        except KeyError as exc:
            raise ValueError(f"the rule reads the battery, body rate and wheels: {exc}") from exc
        # wheel_speed_fraction * scale * max speed = speed; speed @ G^T Js = momentum.
        per_wheel = (np.array([scale[w] for w in wheels]) * p.wheel_max_speed)[:, None]
        meta = RuleMeta(
            thresholds=self.thresholds,
            battery=battery,
            omega=omega,
            wheels=wheels,
            wheel_capacity=p.wheel_capacity,
            sunlit=sunlit_condition(obs_spec),
        )
        arrays = {
            meta.body_inertia: p.inertia * np.array([scale[o] for o in omega]),
            meta.wheel_momentum: per_wheel * p._wheel_matrix_T,
        }
        return meta, arrays

    def wheel_level(self, batch: BatchState, plant: Plant) -> np.ndarray:
        """Momentum the wheels must hold once control resumes, per the smallest wheel's limit."""
        return plant.momentum_level(batch.omega_B, batch.wheel_speeds)

    def act_batch(self, batch: BatchState, plant: Plant) -> np.ndarray:
        return decide(
            self.thresholds,
            batch.charge_J / plant.capacity_J,
            self.wheel_level(batch, plant),
            batch.sunlit > 0.5,
            batch.action,
        )


def constant_policy(mission: MissionConfig, action_name: str) -> ConstantPolicy:
    """A policy that always picks ``action_name``."""
    return ConstantPolicy(mission, action_name)


def rule_based_policy(mission: MissionConfig, **thresholds: float) -> RuleBasedPolicy:
    """The operator's rule (see :class:`RuleBasedPolicy`)."""
    return RuleBasedPolicy(mission, **thresholds)


@dataclass
class Survival:
    """Survival statistics of one policy over seeded full-length episodes.

    Attributes:
        policy: Policy name.
        episodes: Episodes run.
        survival_rate: Fraction that reached the time limit.
        mean_time_alive_days: [day] Mean simulated time until failure or the limit.
        failures: Failures by kind.
        mean_return: Mean episode return under the mission's reward.
        action_shares: Share of the decisions (of copies still flying) that picked each action.
    """

    policy: str
    episodes: int
    survival_rate: float
    mean_time_alive_days: float
    failures: dict[str, int] = field(default_factory=dict)
    mean_return: float = 0.0
    action_shares: dict[str, float] = field(default_factory=dict)


def evaluate(
    mission: MissionConfig,
    policy: Policy,
    episodes: int,
    seed: int = 0,
    duration_s: float | None = None,
) -> Survival:
    """Run ``episodes`` seeded episodes of ``policy`` side by side (episode ``j`` uses seed
    ``seed + j``, as a single env reset with that seed would)."""
    core = TwinCore(mission, episodes, duration_s)
    for j in range(episodes):
        core.seed(j, seed + j)
    core.reset(np.arange(episodes))
    alive = np.ones(episodes, dtype=bool)
    t_end = np.zeros(episodes)
    ret = np.zeros(episodes)
    code = np.zeros(episodes, dtype=np.int64)
    names = mission.action_spec.names
    picks = np.zeros(len(names), dtype=np.int64)
    while alive.any():
        a = policy.act_batch(core.engine.state, core.plant)
        picks += np.bincount(np.asarray(a)[alive], minlength=len(names))[: len(names)]
        b = core.step(a)
        ret += np.where(alive, b.reward, 0.0)
        fail = alive & b.terminated
        code[fail] = b.outcome.failure[fail]
        t_end[fail] = b.outcome.failure_time_s[fail]
        done = alive & (b.terminated | b.truncated)
        t_end[done & ~fail] = b.sim_time_s[done & ~fail]
        alive &= ~done
    failures = {name: int(np.sum(code == k)) for k, name in enumerate(FAILURES) if name}
    return Survival(
        policy=policy.name,
        episodes=episodes,
        survival_rate=float(np.mean(code == 0)),
        mean_time_alive_days=float(np.mean(t_end) / 86400.0),
        failures=failures,
        mean_return=float(np.mean(ret)),
        action_shares={n: float(k) / max(1, int(picks.sum())) for n, k in zip(names, picks,
                                                                          strict=True)},
    )


def baseline_policies(mission: MissionConfig) -> list[Policy]:
    """One constant policy per action, then the rule-based policy."""
    return [constant_policy(mission, a.name) for a in mission.actions] + [
        rule_based_policy(mission)
    ]
