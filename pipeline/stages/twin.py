"""The twin stage: build the mission's env, check it, and score the baselines.

It is light on purpose: the twin is code, not an artifact, so this stage proves the mission
builds a working env (Gymnasium's ``check_env``, same-seed determinism), measures the batched
env's speed, and scores the baseline policies (rule-based and each constant action) on the same
held-out seeded episodes (``train.eval_episodes`` of ``train.eval_duration``) the train stage
evaluates its checkpoints on, so the numbers compare directly.

Output layout::

    twin.json       observation and action specs, check results, env steps/s, baselines
    baselines.csv   one row per baseline policy: survival, return, mean survival time, actions
"""

from __future__ import annotations

import json
import time
import warnings
from typing import Any

import numpy as np

from pipeline.rundir import write_json_atomic
from pipeline.stages.base import StageContext
from pipeline.training.evaluation import EVAL_SEED, twin_vec_env
from schemas.errors import StageError
from schemas.mission import MissionConfig


def _check(mission: MissionConfig) -> dict[str, Any]:
    """Gymnasium's check_env and a same-seed determinism check on the single env."""
    from gymnasium.utils.env_checker import check_env

    from twin import make_env

    env = make_env(mission, seed=0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        try:
            check_env(env.unwrapped if hasattr(env, "unwrapped") else env, skip_render_check=True)
        except Exception as exc:
            raise StageError(f"twin: check_env failed for mission {mission.name!r}: {exc}") from exc
    env.close()
    traces = []
    for _ in range(2):
        env = make_env(mission, seed=123)
        obs, _ = env.reset(seed=123)
        trace = [obs]
        for k in range(50):
            obs, reward, terminated, truncated, _ = env.step(k % env.action_space.n)
            trace.append(np.append(obs, reward))
            if terminated or truncated:
                break
        env.close()
        traces.append(trace)
    same = len(traces[0]) == len(traces[1]) and all(
        np.array_equal(a, b) for a, b in zip(traces[0], traces[1], strict=True)
    )
    if not same:
        raise StageError(
            f"twin: two envs with seed 123 gave different rollouts for mission {mission.name!r}; "
            "hint: some randomness in the twin is not drawn from the env's seeded generator"
        )
    return {"check_env": "passed", "warnings": sorted({str(w.message) for w in caught}),
            "deterministic": True}


def _speed(mission: MissionConfig, n_envs: int, steps: int = 200) -> float:
    """Env steps per second of the batched env (random actions)."""
    vec = twin_vec_env(mission, n_envs, 0, mission.train.episode_duration)
    rng = np.random.default_rng(0)
    vec.reset()
    actions = rng.integers(0, vec.action_space.n, size=(steps, n_envs))
    t0 = time.perf_counter()
    for a in actions:
        vec.step(a)
    elapsed = time.perf_counter() - t0
    vec.close()
    return n_envs * steps / elapsed


def _row(survival: Any) -> dict[str, Any]:
    return {
        "policy": survival.policy,
        "episodes": survival.episodes,
        "survived": int(round(survival.survival_rate * survival.episodes)),
        "survival_rate": round(survival.survival_rate, 4),
        "mean_return": round(survival.mean_return, 4),
        "mean_survival_days": round(survival.mean_time_alive_days, 3),
        "failures": {k: v for k, v in survival.failures.items() if v},
    }


class TwinStage:
    """Build and check the mission's twin; score the baselines on the held-out episodes."""

    name = "twin"
    needs: tuple[str, ...] = ()
    #: The engines' physics is code, not configuration: a change to what they compute for the
    #: same mission (2: the battery's CC-CV taper) bumps this, so no run reuses a stale twin
    #: (and, through its digest, stale training).
    version = 2

    def config_key(self, mission: MissionConfig) -> Any:
        """Everything the env depends on, plus the evaluation episode count."""
        key = mission.model_dump(
            mode="json",
            by_alias=True,
            exclude={"train", "validate_", "bundle", "downlink", "telemetry", "description"},
        )
        key["eval"] = [mission.train.eval_episodes, mission.train.eval_duration]
        return key

    def run(self, ctx: StageContext) -> dict[str, Any]:
        import csv
        import io

        from pipeline.rundir import write_text_atomic

        mission = ctx.mission
        ctx.progress.log("twin: check_env and determinism")
        checks = _check(mission)
        speed = _speed(mission, mission.train.n_envs)
        from twin.baselines import baseline_policies, evaluate

        n = mission.train.eval_episodes
        policies = baseline_policies(mission)
        days = (mission.train.eval_duration or mission.episode.duration) / 86400.0
        bar = ctx.progress.task(f"twin: baselines, {n} x {days:g} d", total=len(policies))
        rows = []
        for policy in policies:
            survival = evaluate(
                mission, policy, n, seed=EVAL_SEED, duration_s=mission.train.eval_duration
            )
            rows.append(_row(survival))
            bar.advance()
        bar.done()
        summary = {
            "mission": mission.name,
            "observation": list(mission.observation_spec.names),
            "actions": list(mission.action_spec.names),
            "episode_days": mission.episode.duration / 86400.0,
            "decision_interval_s": mission.episode.decision_interval,
            "eval_seeds": f"{EVAL_SEED}..{EVAL_SEED + n - 1}",
            "eval_days": days,
            "env_steps_per_s": round(speed),
            "env_steps_per_s_n_envs": mission.train.n_envs,
            **checks,
            "baselines": rows,
        }
        write_json_atomic(ctx.out_dir / "twin.json", summary)
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=list(rows[0]))
        writer.writeheader()
        for r in rows:
            writer.writerow({**r, "failures": json.dumps(r["failures"])})
        write_text_atomic(ctx.out_dir / "baselines.csv", buf.getvalue())
        metrics: dict[str, Any] = {"env_steps_per_s": round(speed)}
        for r in rows:
            metrics[f"{r['policy'].replace(' ', '_')}_survival"] = r["survival_rate"]
        return {"artifacts": {"twin": "twin.json", "baselines": "baselines.csv"},
                "metrics": metrics}
