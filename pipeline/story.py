"""The mission's story for ``pipeline check``: the orbit, the power and momentum budget of each
action, and the telemetry ranges the twin would break.

Everything here is worked out from the mission file and the twin's own models, so what `check`
prints is what training will see:

- the orbit from :class:`~twin.physics.orbit.OrbitModel` sampled over the episode with the
  twin's Sun and cylindrical shadow (period, local time of the ascending node, beta angle,
  eclipse fraction and the longest eclipse);
- per action, the native fast engine holding that action alone for a few orbits from a half-full
  battery and still wheels (orbit-average net battery power, the eclipse discharge rate and the
  depth of discharge over the longest eclipse, wheel momentum build-up per orbit);
- the battery's charger as the twin models it (constant current, then constant voltage: the
  terminal voltage is held at the charge voltage while the current tapers,
  :mod:`twin.physics.battery`), and the ``battery_voltage`` columns whose ``valid_range`` tops
  out below that voltage;
- a day of the twin under random actions written as telemetry, each column's extremes against
  its declared ``valid_range`` (a range narrower than the twin's produces refused records; the
  battery voltage is the CC-CV model's, so it never passes the charge voltage);
- the validate stage's sanity cases and monotone checks in words, each case scored on the
  mission's own rule-based policy over a short nominal rollout: a case the operator's rule
  fails asks for more than the rule does, and every agent the gate judges would be failed by it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from datetime import timedelta

import numpy as np

from schemas.mission import MissionConfig
from schemas.orbit import R_EARTH
from twin.physics.environment import seconds_since_j2000, sun_direction_N, sunlit_cylindrical
from twin.physics.orbit import OrbitModel

#: [rad/s] The Sun's mean motion in right ascension: the nodal drift of a sun-synchronous orbit.
SUN_SYNCHRONOUS_RATE = 2.0 * math.pi / (365.2422 * 86400.0)
#: Local times of the ascending node [h] that words in a mission's description promise.
_LTAN_WORDS = {"dawn-dusk": (6.0, 18.0), "dawn dusk": (6.0, 18.0), "noon-midnight": (0.0, 12.0),
               "noon midnight": (0.0, 12.0)}


@dataclass(frozen=True)
class OrbitStory:
    """The orbit as a team reads it.

    Attributes:
        period_s: [s] Orbital period (with the J2 mean-motion correction).
        perigee_km: Perigee altitude above the equatorial radius.
        apogee_km: Apogee altitude.
        inclination_deg: Inclination.
        node_drift_deg_day: Drift of the ascending node.
        sun_synchronous: The node drifts with the mean Sun (within 5 %).
        ltan_h: Local time of the ascending node at the epoch, hours.
        beta_deg: Beta angle (Sun above the orbit plane) at the epoch, lowest and highest
            over the episode.
        eclipse_fraction: Share of an orbit in the Earth's shadow at the epoch, lowest and
            highest over the episode.
        longest_eclipse_s: [s] The longest single eclipse over the episode.
        days: Span sampled, days from the epoch.
        warnings: What the file says that the orbit does not do.
    """

    period_s: float
    perigee_km: float
    apogee_km: float
    inclination_deg: float
    node_drift_deg_day: float
    sun_synchronous: bool
    ltan_h: float
    beta_deg: tuple[float, float, float]
    eclipse_fraction: tuple[float, float, float]
    longest_eclipse_s: float
    days: float
    warnings: tuple[str, ...] = ()


@dataclass(frozen=True)
class ActionBudget:
    """One action held alone, from a half-full battery and still wheels.

    Attributes:
        action: Action name.
        net_power_W: [W] Orbit-average net power into the battery over the first orbit.
        eclipse_power_W: [W] Net battery power in eclipse (negative: discharging); NaN when no
            decision interval falls wholly in eclipse.
        longest_eclipse_dod: Depth of discharge over the orbit's longest eclipse at that rate,
            as a share of capacity.
        wheel_growth_per_orbit: Growth of the largest wheel speed fraction per orbit (negative:
            the action dumps momentum).
        failure: The failure that ended the hold early, with when, or None.
    """

    action: str
    net_power_W: float
    eclipse_power_W: float
    longest_eclipse_dod: float
    wheel_growth_per_orbit: float
    failure: str | None = None


@dataclass(frozen=True)
class RangeWarning:
    """A column whose declared valid range is narrower than what the twin produces.

    Attributes:
        column: Telemetry column.
        unit: Its unit.
        declared: The declared ``valid_range``.
        produced: Lowest and highest value the twin wrote.
    """

    column: str
    unit: str
    declared: tuple[float, float]
    produced: tuple[float, float]


@dataclass(frozen=True)
class CaseStory:
    """A sanity case or a monotone check of ``validate:``, in words.

    Attributes:
        name: Case or check name.
        kind: ``sanity`` or ``monotone``.
        text: What it asks, e.g. ``battery 0-15 %, wheels 0-25 %, sunlit -> charge``.
        rule_pass_rate: Sanity cases: the rule-based policy's pass rate on the case's states
            (None for monotone checks, or when the observation lacks what the rule reads).
        needed: Sanity cases: the pass rate the gate needs.
    """

    name: str
    kind: str
    text: str
    rule_pass_rate: float | None = None
    needed: float | None = None

    @property
    def rule_fails(self) -> bool:
        return (self.rule_pass_rate is not None and self.needed is not None
                and self.rule_pass_rate < self.needed)


@dataclass(frozen=True)
class BatteryStory:
    """The battery and its charger as the twin models them (CC-CV).

    Attributes:
        capacity_J: [J] Capacity.
        charge_voltage_V: [V] The constant-voltage limit.
        voltage_declared: ``battery.charge_voltage`` is declared (else the OCV curve's top).
        charge_current_A: [A] The constant-current limit (``inf``: the panels limit it).
        full_fraction: The charge fraction where the open-circuit voltage reaches the limit.
        below_limit: ``battery_voltage`` columns whose ``valid_range`` tops out below the
            limit, each ``(column, unit, declared range, the limit in the column's unit)``: a
            battery the charger holds at its limit writes records they refuse.
    """

    capacity_J: float
    charge_voltage_V: float
    voltage_declared: bool
    charge_current_A: float
    full_fraction: float
    below_limit: tuple[tuple[str, str, tuple[float, float], float], ...] = ()


@dataclass(frozen=True)
class MissionStory:
    """What :func:`mission_story` found."""

    orbit: OrbitStory
    budgets: tuple[ActionBudget, ...]
    ranges: tuple[RangeWarning, ...] = field(default=())
    cases: tuple[CaseStory, ...] = field(default=())
    battery: BatteryStory | None = None


def battery_story(mission: MissionConfig) -> BatteryStory:
    """The battery's capacity and charger limits (:class:`BatteryStory`)."""
    b = mission.battery
    below = []
    for col in mission.translator_config.columns:
        if col.signal == "battery_voltage" and col.valid_max < b.charge_voltage_V:
            spec = mission.telemetry.columns[col.column]
            limit = (b.charge_voltage_V - col.si_offset) / col.si_factor
            below.append((col.column, col.unit, tuple(spec.valid_range), limit))
    return BatteryStory(float(b.capacity), b.charge_voltage_V, b.charge_voltage is not None,
                        b.charge_current_A, b.full_charge_fraction, tuple(below))


def _sun_ra(t_j2000_s: float) -> float:
    sun, _ = sun_direction_N(np.array([t_j2000_s]))
    return float(math.atan2(sun[0, 1], sun[0, 0]))


def _orbit_normal(model: OrbitModel, t_s: float) -> np.ndarray:
    raan = model.raan_rad + model.raan_rate * t_s
    si = math.sin(model.i_rad)
    return np.array([si * math.sin(raan), -si * math.cos(raan), math.cos(model.i_rad)])


def orbit_story(mission: MissionConfig, step_s: float = 10.0, samples: int = 60) -> OrbitStory:
    """The orbit over the episode: ``samples`` single orbits spread over its duration, each
    sampled every ``step_s`` with the twin's Sun and shadow."""
    orbit = mission.orbit
    model = OrbitModel.from_orbit(orbit)
    epoch = orbit.epoch_utc
    t0 = seconds_since_j2000(epoch)
    days = float(mission.episode.duration) / 86400.0
    period = model.period_s
    M0 = float(model.M0_rad)
    offsets = np.linspace(0.0, max(0.0, float(mission.episode.duration) - period), samples)
    t_orbit = np.arange(0.0, period, step_s)
    betas, fractions, longest = [], [], 0.0
    for start in offsets:
        t = start + t_orbit
        r, _ = model.state(np.full_like(t, M0), t)
        sun, _ = sun_direction_N(t0 + t)
        lit = sunlit_cylindrical(r, sun) > 0.5
        dark = ~lit
        fractions.append(float(dark.mean()))
        betas.append(math.degrees(math.asin(float(np.clip(_orbit_normal(model, start) @ sun[0],
                                                          -1.0, 1.0)))))
        if dark.any() and not dark.all():
            # Longest run of shadow samples, the orbit seen as a ring.
            ring = np.concatenate((dark, dark))
            run = best = 0
            for d in ring:
                run = run + 1 if d else 0
                best = max(best, run)
            longest = max(longest, min(best, dark.size) * step_s)
        elif dark.all():
            longest = max(longest, period)
    ltan = (12.0 + math.degrees(model.raan_rad - _sun_ra(t0)) / 15.0) % 24.0
    drift = model.raan_rate * 86400.0
    sso = abs(model.raan_rate - SUN_SYNCHRONOUS_RATE) < 0.05 * SUN_SYNCHRONOUS_RATE
    el = orbit.keplerian
    warnings = []
    text = (mission.description or "").lower()
    for word, times in _LTAN_WORDS.items():
        if word in text:
            gap = min(min(abs(ltan - h), 24.0 - abs(ltan - h)) for h in times)
            if gap > 1.5:
                warnings.append(
                    f"the description says {word!r} but the ascending node crosses at "
                    f"{ltan:04.1f} h local time (a {word} orbit crosses near "
                    f"{' or '.join(f'{h:02.0f} h' for h in times)}): check orbit.raan against "
                    f"the epoch {epoch:%Y-%m-%d %H:%M} UTC"
                )
            break
    claims_sso = "sun-synchronous" in text or "sun synchronous" in text or "sso" in text.split()
    if claims_sso and not sso:
        warnings.append(
            f"the description says sun-synchronous but the node drifts "
            f"{math.degrees(drift):.3f} deg/day (sun-synchronous: "
            f"{math.degrees(SUN_SYNCHRONOUS_RATE * 86400):.4f}): check orbit.inclination"
        )
    return OrbitStory(
        period_s=period,
        perigee_km=(el["a"] * (1 - el["e"]) - R_EARTH) / 1e3,
        apogee_km=(el["a"] * (1 + el["e"]) - R_EARTH) / 1e3,
        inclination_deg=math.degrees(el["i"]),
        node_drift_deg_day=math.degrees(drift),
        sun_synchronous=bool(sso),
        ltan_h=ltan,
        beta_deg=(betas[0], min(betas), max(betas)),
        eclipse_fraction=(fractions[0], min(fractions), max(fractions)),
        longest_eclipse_s=longest,
        days=days,
        warnings=tuple(warnings),
    )


def _native_fast(mission: MissionConfig) -> MissionConfig:
    twin = mission.twin.model_copy(update={"engine": "native", "fidelity": "fast",
                                           "random_start": False})
    return mission.model_copy(update={"twin": twin})


def action_budgets(
    mission: MissionConfig, orbits: int = 3, longest_eclipse_s: float | None = None, seed: int = 0
) -> tuple[ActionBudget, ...]:
    """Each action held alone for ``orbits`` orbits on the native fast engine (one copy per
    action, the same seeded start, battery at half charge, wheels still)."""
    from twin.engines import make_engine
    from twin.state import FAILURES

    mission = _native_fast(mission)
    names = [a.name for a in mission.action_spec.actions]
    n = len(names)
    model = OrbitModel.from_orbit(mission.orbit)
    interval = float(mission.episode.decision_interval)
    steps_per_orbit = max(1, round(model.period_s / interval))
    steps = steps_per_orbit * orbits
    engine = make_engine(mission, n, steps * interval)
    engine.reset(np.arange(n), [np.random.default_rng(seed) for _ in range(n)])
    s = engine.state
    capacity = float(mission.battery.capacity)
    s.charge_J[:] = 0.5 * capacity
    s.wheel_speeds[:] = 0.0
    max_speed = np.array([w.max_speed for w in mission.reaction_wheels], dtype=float)
    charge = [s.charge_J.copy()]
    sunlit = [s.sunlit.copy()]
    wheel = [np.max(np.abs(s.wheel_speeds) / max_speed, axis=1) if n and max_speed.size
             else np.zeros(n)]
    failure: list[str | None] = [None] * n
    actions = np.arange(n)
    alive = np.ones(n, dtype=bool)
    for _ in range(steps):
        outcome = engine.advance(actions)
        charge.append(s.charge_J.copy())
        sunlit.append(s.sunlit.copy())
        wheel.append(np.max(np.abs(s.wheel_speeds) / max_speed, axis=1) if max_speed.size
                     else np.zeros(n))
        for i in np.flatnonzero(alive & (outcome.failure > 0)):
            failure[i] = (f"{FAILURES[int(outcome.failure[i])]} after "
                          f"{float(outcome.failure_time_s[i]) / 60:.0f} min")
            alive[i] = False
        if not alive.any():
            break
    charge_a, lit_a, wheel_a = np.array(charge), np.array(sunlit), np.array(wheel)
    k = min(steps_per_orbit, len(charge_a) - 1)
    out = []
    for i, name in enumerate(names):
        net = (charge_a[k, i] - charge_a[0, i]) / (k * interval) if k else float("nan")
        dark = (lit_a[:-1, i] < 0.5) & (lit_a[1:, i] < 0.5)
        eclipse = (float(np.mean((charge_a[1:, i] - charge_a[:-1, i])[dark]) / interval)
                   if dark.any() else float("nan"))
        dod = (-eclipse * longest_eclipse_s / capacity
               if longest_eclipse_s is not None and math.isfinite(eclipse) else float("nan"))
        done = len(wheel_a) - 1
        growth = (float(wheel_a[done, i] - wheel_a[0, i]) / (done / steps_per_orbit)
                  if done else float("nan"))
        out.append(ActionBudget(name, float(net), eclipse, dod, growth, failure[i]))
    return tuple(out)


def range_warnings(mission: MissionConfig, seed: int = 0, days: float = 1.0) -> tuple[RangeWarning,
                                                                                       ...]:
    """A day of the twin under random actions as telemetry, each column against its declared
    ``valid_range``."""
    from flight_bundle.conversions import Decoding
    from pipeline.telemetry_writer import rollout_records

    records = rollout_records(_native_fast(mission), seed, days * 86400.0)
    out = []
    for column, spec in mission.telemetry.columns.items():
        if spec.valid_range is None or spec.states is not None or spec.threshold is not None:
            continue
        values = np.array([r[column] for r in records if column in r], dtype=float)
        values = values[np.isfinite(values)]
        decode = Decoding.of(spec.decode or "")
        if decode is not None:  # the range is in the unit, after decoding and scaling
            values = np.array([decode(v) for v in values])
        values = values * (1.0 if spec.scale is None else spec.scale) + (spec.offset or 0.0)
        if values.size == 0:
            continue
        lo, hi = float(values.min()), float(values.max())
        if lo < spec.valid_range[0] or hi > spec.valid_range[1]:
            out.append(RangeWarning(column, spec.unit, tuple(spec.valid_range), (lo, hi)))
    return tuple(out)


def _feature_words(feature: str) -> str:
    if feature == "battery_charge":
        return "battery"
    if feature == "wheel_saturation":
        return "wheels"
    return "wheel " + feature[len("wheel_saturation["):-1]


def _span_words(feature: str, low: float, high: float) -> str:
    return f"{_feature_words(feature)} {100 * low:g}-{100 * high:g} %"


def case_stories(mission: MissionConfig, episodes: int = 2, days: float = 1.0) -> tuple[
        CaseStory, ...]:
    """``validate:``'s cases and checks in words; each sanity case scored on the rule-based
    policy over ``episodes`` nominal rollouts of ``days`` (the validate stage scores it again on
    its own, longer backgrounds)."""
    from pipeline.validation.backgrounds import collect_backgrounds
    from pipeline.validation.checks import rule_based_probs, sanity_case
    from pipeline.validation.sampling import InputSpace, resolve_action

    settings = mission.validate_settings
    names = mission.action_spec.names
    kinds = tuple(a.kind for a in mission.actions)
    rule = rule_based_probs(_native_fast(mission))
    backgrounds = None
    if rule is not None and settings.sanity_cases:
        short = settings.model_copy(update={
            "background_episodes": episodes,
            "background_duration": min(float(settings.background_duration), days * 86400.0),
        })
        backgrounds = collect_backgrounds(_native_fast(mission), short)
    space = InputSpace(mission.observation_spec, [w.name for w in mission.reaction_wheels])
    out = []
    for i, case in enumerate(settings.sanity_cases):
        where = f"validate.sanity_cases[{case.name}]"
        action = names[resolve_action(case.expect or str(case.forbid), names, kinds, where)]
        region = ", ".join(_span_words(k, v.low, v.high) for k, v in case.region.items())
        light = "" if case.lighting == "any" else f", {case.lighting}"
        verb = action if case.expect is not None else f"not {action}"
        text = (f"{region}{light} -> {verb} (p >= {case.min_probability:.2f} in "
                f"{100 * case.min_pass_rate:g} % of states)")
        rate = None
        if backgrounds is not None:
            rate = sanity_case(rule, space, backgrounds, case, names, kinds,
                               settings.seed + 211 * (i + 1))["pass_rate"]
        out.append(CaseStory(case.name, "sanity", text, rate, case.min_pass_rate))
    for check in settings.monotone:
        where = f"validate.monotone[{check.name}]"
        action = names[resolve_action(check.action, names, kinds, where)]
        a, b = (check.low, check.high) if check.toward == "high" else (check.high, check.low)
        held = "".join(f", {_span_words(k, v.low, v.high)}" for k, v in check.region.items())
        light = "" if check.lighting == "any" else f", {check.lighting}"
        out.append(CaseStory(check.name, "monotone", (
            f"p({action}) rises by >= {check.margin:.2f} as {_feature_words(check.sweep)} "
            f"{'go' if check.sweep == 'wheel_saturation' else 'goes'} "
            f"{100 * a:g} -> {100 * b:g} %{held}{light}")))
    return tuple(out)


def mission_story(mission: MissionConfig) -> MissionStory:
    """The orbit, the per-action budgets, the range warnings and the cases of ``mission`` (its
    declared spacecraft: the ``uncertainty:`` section's draws are left out)."""
    from schemas.uncertainty import nominal

    mission = nominal(mission)
    orbit = orbit_story(mission)
    return MissionStory(
        orbit=orbit,
        budgets=action_budgets(mission, longest_eclipse_s=orbit.longest_eclipse_s),
        ranges=range_warnings(mission),
        cases=case_stories(mission),
        battery=battery_story(mission),
    )


def epoch_span(mission: MissionConfig) -> str:
    """``"2021-03-20 .. 2021-09-18"``: the dates an episode can fly."""
    start = mission.orbit.epoch_utc
    end = start + timedelta(seconds=float(mission.episode.duration))
    return f"{start:%Y-%m-%d} .. {end:%Y-%m-%d}"
