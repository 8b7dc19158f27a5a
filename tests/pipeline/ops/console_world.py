"""A console world for the tests and benchmarks/console.py: keys, a bundle carrying lime's
trained agent, a validate report computed on it, and a ledger fed through the real ingest.

The policy is lime's trained agent (``tests/data/lime_agent_numpy``). The downlink is
synthetic: a circular-orbit day/night cycle (sunlit 60 of every 95 minutes), a battery that charges in
sunlight and drains in umbra, wheels that creep up and are dumped, one decision per
``period_s``; each decision's probabilities and action are the bundle policy's own on its
observation, as onboard.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

ORBIT_S = 95 * 60.0
SUNLIT_S = 60 * 60.0
OPERATOR = "ana"
PASSWORD = "correct horse battery"


@dataclass
class World:
    root: Path
    mission: object
    bundle: Path
    keys: Path
    validate_dir: Path
    ops_dir: Path
    ledger_url: str
    decisions: int


#: lime's trained agent as the bundle carries it (tests/data/lime_agent_numpy/README.md).
AGENT = Path(__file__).resolve().parents[2] / "data" / "lime_agent_numpy"


def lime_agent(spec, action_names):
    """lime's trained agent (meta, arrays), checked against the mission's specs."""
    from schemas.bundle import PolicyMeta

    meta = PolicyMeta.model_validate_json((AGENT / "policy.json").read_text())
    if tuple(meta.observation_names) != tuple(spec.names) or tuple(meta.action_names) != tuple(
            action_names):
        raise ValueError(f"{AGENT}: the agent's observation or actions are not lime's; "
                         "re-export it (see the README there)")
    with np.load(AGENT / "policy.npz") as z:
        arrays = {k: z[k] for k in z.files}
    return meta, arrays


def trajectory(spec, n: int, period_s: float, seed: int = 0):
    """Synthetic raw states over ``n`` decisions: (times, normalised obs [n, d], sunlit [n])."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * period_s
    phase = (t % ORBIT_S) / ORBIT_S
    sunlit = (t % ORBIT_S) < SUNLIT_S
    raw = np.zeros((n, spec.size))
    scale = np.array([c.scale for c in spec.components])
    ang = 2 * np.pi * phase
    r, v = 6.878e6, 7.61e3
    for i, (f, g) in enumerate(((np.cos, 1.0), (np.sin, 1.0))):
        raw[:, spec.index(f"r_BN_N[{i}]")] = r * f(ang) * g
    raw[:, spec.index("v_BN_N[0]")] = -v * np.sin(ang)
    raw[:, spec.index("v_BN_N[1]")] = v * np.cos(ang)
    for i in range(3):
        raw[:, spec.index(f"sigma_BN[{i}]")] = 0.3 * np.sin(ang * (i + 1) + i)
        raw[:, spec.index(f"omega_BN_B[{i}]")] = rng.normal(0, np.radians(0.5), n)
    # battery: a slow random walk through the day/night cycle, kept in [3 %, 100 %]
    per = period_s / 60.0
    step = np.where(sunlit, 0.005 * per, -0.008 * per) + rng.normal(0, 0.02 * np.sqrt(per), n)
    bat = np.empty(n)
    level = 0.7
    for k in range(n):
        level = min(1.0, max(0.03, level + step[k]))
        bat[k] = level
    raw[:, spec.index("battery_charge_fraction")] = bat
    for i in range(3):  # wheels creep up and are dumped when near the limit
        w = np.empty(n)
        level, sign = rng.uniform(0, 0.5), (1.0 if i % 2 == 0 else -1.0)
        creep = rng.uniform(0.001, 0.004) * period_s / 60.0
        for k in range(n):
            level = level + creep + rng.normal(0, 0.002)
            if level > 0.93:
                level = rng.uniform(0.05, 0.2)
            w[k] = sign * max(0.0, level)
        raw[:, spec.index(f"wheel_speed_fraction[{i}]")] = w
    sun = rng.normal(0, 1, (n, 3))
    sun /= np.linalg.norm(sun, axis=1, keepdims=True)
    sun[~sunlit] = 0.0
    for i in range(3):
        raw[:, spec.index(f"sun_B[{i}]")] = sun[:, i]
    return t, raw / scale, sunlit


def decision_frame(bundle, obs, times, sunlit, layout_id: int = 7):
    """The decoded-downlink decisions table ``pipeline.ops.ingest`` reads (its column names)."""
    import polars as pl

    spec, policy = bundle.observation_spec, bundle.policy
    probs = policy.probs(obs)
    idx = np.argmax(probs, axis=1)
    names = policy.action_names
    scale = np.array([c.scale for c in spec.components])
    raw = obs * scale
    cols = {
        "run": np.zeros(len(obs), dtype=np.int64),
        "layout_id": np.full(len(obs), layout_id, dtype=np.int64),
        "cycle": np.arange(len(obs), dtype=np.int64),
        "time [s]": times,
        "action": [names[i] for i in idx],
        "authority": [bundle.authority.of(names[i]) for i in idx],
        "approval": ["autonomous" if bundle.authority.of(names[i]) == "autonomous" else "pending"
                     for i in idx],
    }
    for a, name in enumerate(names):
        cols[f"prob.{name}"] = probs[:, a]
    for j, c in enumerate(spec.components):
        cols[f"obs.{c.name} [1]"] = obs[:, j]
    for i, col in enumerate(("RW1_SPEED", "RW2_SPEED", "RW3_SPEED")):
        cols[f"tlm.{col} [rpm]"] = raw[:, spec.index(f"wheel_speed_fraction[{i}]")] * 6000.0
    cols["tlm.EPS_BATT_V [V]"] = 6.4 + 1.8 * raw[:, spec.index("battery_charge_fraction")]
    for i, col in enumerate(("CSS_SUN_X", "CSS_SUN_Y", "CSS_SUN_Z")):
        cols[f"tlm.{col} [1]"] = raw[:, spec.index(f"sun_B[{i}]")]
    return pl.DataFrame(cols)


def validate_light(mission, policy, out_dir: Path, backgrounds) -> dict:
    """The validate report's sanity cases, a grid's plots and its attribution, on the agent over
    synthetic backgrounds (no survival episodes: the world needs the report's shape, quickly)."""
    from pipeline.explain import grid as eg
    from pipeline.validation import checks, plots, report
    from pipeline.validation.sampling import InputSpace, grid_observations, sample_grid
    from schemas.validate_settings import Grid, GridAxis

    spec, names = mission.observation_spec, mission.action_spec.names
    kinds = tuple(a.kind for a in mission.action_spec.actions)
    wheels = [w.name for w in mission.reaction_wheels]
    space = InputSpace(spec, wheels)
    grid = Grid(x=GridAxis(feature="wheel_saturation", points=11),
                y=GridAxis(feature="battery_charge", points=11))
    out_dir.mkdir(parents=True, exist_ok=True)
    result = sample_grid(policy.probs, space, grid, backgrounds, 8, len(names), 1)
    figs = plots.render_all(result, names, kinds, out_dir, mission.name, kinds=("blend",))
    obs, _, _, _ = grid_observations(space, grid, backgrounds, 2, 1)
    att = eg.grid_attribution(policy.probs, spec, names, obs, grid=grid.name, wheel_names=wheels)
    att["figure"] = eg.render(att, out_dir / f"{grid.name}_attribution.png", mission.name).name
    out = {
        "format": report.REPORT_FORMAT, "mission": mission.name, "policy": str(AGENT),
        "sanity_cases": [checks.sanity_case(policy.probs, space, backgrounds, c, names, kinds,
                                            11 + i) for i, c in
                         enumerate(mission.validate_settings.sanity_cases)],
        "figures": {grid.name: {k: p.name for k, p in figs.items()}},
        "attribution": [att],
    }
    out["gate"] = report.gate(out, 0.0)
    report.write_json(out_dir, out)
    return out


def backgrounds_of(spec, n: int = 256, seed: int = 3):
    from pipeline.validation.sampling import Backgrounds

    t, obs, sunlit = trajectory(spec, n * 7, 97.0, seed)
    return Backgrounds(obs=obs[::7], eclipse=~sunlit[::7])


def build_world(root: Path, mission, *, days: float = 2.0, period_s: float = 600.0,
                seed: int = 0, trust=None) -> World:
    """Keys, bundle, validate report, operators and a ledger of ``days`` of decisions."""
    from flight_bundle.bundle import load_bundle
    from pipeline.ops.console.auth import hash_password
    from pipeline.ops.db import url_for
    from pipeline.ops.ingest import Tables, ingest_tables
    from pipeline.ops.ledger import Ledger
    from pipeline.signing import keygen, operator_keygen, update_files_for_bundle
    from pipeline.training.export import bundle_files, make_manifest, write_bundle
    from schemas.bundle import DownlinkConfig, ValidationSummary

    root = Path(root)
    if trust is not None:
        mission = mission.model_copy(update={"trust": trust})
    keys = root / "keys"
    keygen(keys)
    operator_keygen(keys, OPERATOR)
    spec, actions = mission.observation_spec, mission.action_spec
    meta, arrays = lime_agent(spec, actions.names)
    files = bundle_files(meta, arrays, spec, actions, mission.translator_config,
                         DownlinkConfig())
    files.update(update_files_for_bundle(key_dir=keys))
    # The gate verdict in the manifest comes from the report computed below.
    from flight_bundle.inference import NumpyPolicy

    validate_dir = root / "validate"
    rep = validate_light(mission, NumpyPolicy(meta, arrays), validate_dir, backgrounds_of(spec))
    summary = ValidationSummary(passed=rep["gate"]["passed"],
                                reasons=tuple(rep["gate"]["reasons"]))
    manifest = make_manifest(mission.name, files, summary, spec.size, meta.action_names)
    bundle_dir = root / "bundle"
    write_bundle(files, manifest, bundle_dir, None)
    bundle = load_bundle(bundle_dir)
    n = int(days * 86400.0 / period_s)
    t, obs, sunlit = trajectory(spec, n, period_s, seed)
    # the latest pass: a wheel near its limit, so the newest recommendations (still within an
    # approval's lifetime) ask to desaturate
    last = max(1, int(1800.0 / period_s))
    w0 = spec.index("wheel_speed_fraction[0]")
    obs[-last:, w0] = 0.93 / spec.components[w0].scale
    obs[-last:, spec.index("battery_charge_fraction")] = 0.62
    ops_dir = root / "ops"
    ops_dir.mkdir(parents=True, exist_ok=True)
    url = url_for(ops_dir)
    ledger = Ledger(url)
    tables = Tables(decision_frame(bundle, obs, t, sunlit), _no_events(), [], {})
    scales = {c.name: c.scale for c in spec.components}
    ingest_tables(ledger.engine, tables, "synthetic downlink", mission.trust.outcome_decisions,
                  scales)
    ledger.add_operator(OPERATOR, hash_password(PASSWORD))
    ledger.close()
    return World(root, mission, bundle_dir, keys, validate_dir, ops_dir, url, n)


def _no_events():
    import polars as pl

    return pl.DataFrame({"run": [], "time [s]": [], "kind": [], "detail": []},
                        schema={"run": pl.Int64, "time [s]": pl.Float64, "kind": pl.String,
                                "detail": pl.String})


def small_trust():
    """drift: criteria a two-day ledger cannot meet; desaturate: one approval earns it."""
    from schemas.trust import ActionTrust, Trust

    return Trust(actions={
        "drift": ActionTrust(min_reviewed=200, min_agreement=0.98, min_days_recommend=30),
        "desaturate": ActionTrust(min_reviewed=1, min_agreement=0.5, min_days_recommend=0),
    })
