"""The validate stage: sample the trained policy's input space, check it, gate the bundle.

Inputs: the train stage's output dir (``best/policy.zip`` + ``meta.json``). Outputs in the
stage dir: ``report.json`` (every number, and ``report["gate"] = {"passed", "reasons",
"checks"}`` that the bundle stage obeys), ``report.md`` (plots and tables for a person), the
PNGs, and ``backgrounds.npz`` (the background states and the parity states, so the bundle stage
can rerun the numpy-vs-torch comparison on exactly these inputs).

:func:`validate_policy` is the whole stage as a function of a mission and a ``probs`` policy, so
tests and ``pipeline validate`` run it without the runner.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from pipeline.validation import checks, plots, report
from pipeline.validation.parity import BACKGROUNDS_FILE, export_parity
from pipeline.validation.sampling import (
    Backgrounds,
    InputSpace,
    as_probs_fn,
    grid_observations,
    sample_grid,
)
from schemas.errors import StageError

if TYPE_CHECKING:
    from collections.abc import Callable

    from pipeline.progress import Progress
    from pipeline.stages.base import StageContext
    from schemas.mission import MissionConfig

#: Bump when the report's content or layout changes (reruns the stage).
#: 5: several training seeds gated and chosen; 4: engines name a fidelity, the robustness table;
#: 3: the attribution section.
VERSION = 5
#: Backgrounds held fixed for each monotone sweep point.
MONOTONE_BACKGROUNDS = 64
#: Background states per grid cell for the aggregated attribution.
ATTRIBUTION_BACKGROUNDS = 2


def _log(progress: Progress | None, message: str) -> None:
    if progress is not None:
        progress.log(message)


def validate_policy(
    mission: MissionConfig,
    policy: Any,
    out_dir: Path,
    *,
    policy_label: str = "",
    backgrounds: Backgrounds | None = None,
    survival: Callable[..., dict[str, Any]] | None = None,
    exported: Any = None,
    against: dict[str, Any] | None = None,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """Run every check on a policy, write the report and the PNGs, return the report.

    Args:
        mission: The resolved mission (its ``validate`` section drives everything).
        policy: A policy object with ``.probs(obs)`` (torch or numpy) or a ``probs`` callable.
        out_dir: Where report.json, report.md, the PNGs and backgrounds.npz go.
        policy_label: Where the policy came from (for the report).
        backgrounds: Background states; default: drawn from nominal twin rollouts.
        survival: ``survival(mission, agent_probs, settings, engine, progress) -> dict``;
            default: :func:`pipeline.validation.survival.survival_comparison`.
        exported: An exported policy (the flight bundle's numpy policy) to compare with
            ``policy`` (numpy-vs-torch parity), or None.
        against: With an agent of another mission (:mod:`pipeline.validation.against`), how it
            was mapped (``Mapped.info``); written to the report.
        progress: A :class:`pipeline.progress.Progress` (or None).

    Raises:
        StageError: the policy's observation or actions disagree with the mission, or a
            check cannot run.
        ConfigError: a validate setting names a feature or action the mission does not have.
    """
    settings = mission.validate_settings
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    spec = mission.observation_spec
    action_names = mission.action_spec.names
    action_kinds = tuple(a.kind for a in mission.action_spec.actions)
    _check_policy_specs(policy, spec.names, action_names)
    probs_fn = as_probs_fn(policy)
    space = InputSpace(spec, [w.name for w in mission.reaction_wheels])
    seed = settings.seed
    t0 = time.perf_counter()
    if backgrounds is None:
        from pipeline.validation.backgrounds import collect_backgrounds

        backgrounds = collect_backgrounds(mission, settings, progress)
    _log(progress, f"validate: {len(backgrounds)} background states")

    out: dict[str, Any] = {
        "format": report.REPORT_FORMAT,
        "mission": mission.name,
        "policy": policy_label,
        "actions": list(action_names),
        "backgrounds": {
            "states": len(backgrounds),
            "episodes": settings.background_episodes,
            "duration_s": settings.background_duration,
            "eclipse_fraction": float(np.mean(backgrounds.eclipse)),
            "per_cell": settings.backgrounds_per_cell,
        },
        "grids": {},
        "figures": {},
        "responsiveness": [],
        "randomized": {"grids": []},
        "attribution": [],
    }
    if against is not None:
        out["against"] = against
    fresh = checks.randomized_probs(policy, seed=seed + 7919)
    if fresh is None:
        out["randomized"]["skipped"] = "the policy has no weights to randomise (hand-written)"
    parity_states = [backgrounds.obs]
    for g, grid in enumerate(settings.grids):
        grid_seed = seed + 101 * (g + 1)
        per_cell = settings.backgrounds_per_cell
        result = sample_grid(probs_fn, space, grid, backgrounds, per_cell, len(action_names),
                             grid_seed)
        figs = plots.render_all(result, action_names, action_kinds, out_dir, mission.name)
        out["figures"][grid.name] = {k: p.name for k, p in figs.items()}
        out["grids"][grid.name] = {
            "x": {"feature": grid.x.feature, "values": result.x.tolist()},
            "y": {"feature": grid.y.feature, "values": result.y.tolist()},
            "lighting": grid.lighting,
            "mean_probabilities": np.round(result.probs, 5).tolist(),
            "argmax": result.argmax.tolist(),
            "sampled": result.sampled.tolist(),
        }
        out["responsiveness"].append(
            checks.responsiveness(result, action_names, settings.min_action_change)
        )
        if fresh is not None:
            rnd = sample_grid(fresh, space, grid, backgrounds, per_cell, len(action_names),
                              grid_seed)
            rfig = plots.render(
                rnd, "blend", action_names, action_kinds,
                out_dir / f"{grid.name}_blend_randomized.png", mission.name,
                " (same network, randomised weights)",
            )
            out["figures"][grid.name]["blend_randomized"] = rfig.name
            out["randomized"]["grids"].append(
                checks.compare_grids(result, rnd, settings.randomized_min_difference)
            )
        obs, _, _, _ = grid_observations(space, grid, backgrounds, per_cell, grid_seed)
        parity_states.append(obs)
        out["attribution"].append(_attribution(mission, probs_fn, space, grid, backgrounds,
                                               grid_seed, out_dir))
    _log(progress, f"validate: grids sampled in {time.perf_counter() - t0:.1f} s")

    rule_based = checks.rule_based_probs(mission)  # scored on every case's states, ungated
    out["sanity_cases"] = [
        checks.sanity_case(probs_fn, space, backgrounds, case, action_names, action_kinds,
                           seed + 211 * (i + 1), rule_based)
        for i, case in enumerate(settings.sanity_cases)
    ]
    out["monotone"] = [
        checks.monotone_response(probs_fn, space, backgrounds, m, action_names, action_kinds,
                                 MONOTONE_BACKGROUNDS, seed + 307 * (i + 1))
        for i, m in enumerate(settings.monotone)
    ]
    states = np.concatenate(parity_states, axis=0)
    np.savez_compressed(
        out_dir / BACKGROUNDS_FILE,
        obs=backgrounds.obs,
        eclipse=backgrounds.eclipse,
        parity_states=states,
        observation_names=np.array(spec.names),
    )
    if exported is not None:
        out["parity"] = export_parity(
            probs_fn, spec.names, action_names, exported, states, settings.parity_tolerance
        )
    else:
        out["parity"] = {"skipped": "no bundle compared (the bundle stage compares after export)"}

    from pipeline.validation.survival import flights

    if survival is None:
        from pipeline.validation.survival import survival_comparison as survival
    out["survival"] = {}
    for flight in flights(mission, settings):
        t1 = time.perf_counter()
        out["survival"][flight] = survival(mission, probs_fn, settings, flight, progress)
        _log(progress, f"validate: survival on {flight} in {time.perf_counter() - t1:.1f} s")

    gated = None if settings.survival_vs_rule == "every_engine" else (settings.engines[0],)
    out["robustness"] = report.robustness(out, gated)
    out["gate"] = report.gate(out, settings.survival_margin, gated)
    out["headline"] = headline(out)
    out["duration_s"] = time.perf_counter() - t0
    report.write_json(out_dir, out)
    report.write_markdown(out_dir, out)
    return out


def _attribution(mission, probs_fn, space, grid, backgrounds, seed, out_dir) -> dict[str, Any]:
    """The grid's aggregated attribution (:mod:`pipeline.explain.grid`) and its PNG."""
    from pipeline.explain import grid as explain_grid

    obs, _, _, _ = grid_observations(space, grid, backgrounds, ATTRIBUTION_BACKGROUNDS, seed)
    item = explain_grid.grid_attribution(
        probs_fn, mission.observation_spec, mission.action_spec.names, obs, grid=grid.name,
        wheel_names=[w.name for w in mission.reaction_wheels],
    )
    fig = explain_grid.render(item, out_dir / f"{grid.name}_attribution.png", mission.name)
    item["figure"] = fig.name
    return item


def _check_policy_specs(policy: Any, obs_names: tuple[str, ...], actions: tuple[str, ...]):
    spec = getattr(policy, "obs_spec", None)
    if spec is not None and tuple(spec.names) != tuple(obs_names):
        raise StageError(
            f"validate: the policy was trained on observation {list(spec.names)}, the mission "
            f"emits {list(obs_names)}; hint: retrain (pipeline run --from train)"
        )
    names = getattr(policy, "action_names", None)
    if names is not None and tuple(names) != tuple(actions):
        raise StageError(
            f"validate: the policy chooses {list(names)}, the mission declares {list(actions)}; "
            "hint: retrain (pipeline run --from train)"
        )


def headline(out: dict[str, Any]) -> dict[str, float | int | str | bool | None]:
    """Flat headline figures (the bundle manifest copies these)."""
    h: dict[str, float | int | str | bool | None] = {"gate_passed": out["gate"]["passed"]}
    cases = out.get("sanity_cases", [])
    h["sanity_passed"] = sum(c["passed"] for c in cases)
    h["sanity_total"] = len(cases)
    for c in cases:
        h[f"sanity_{c['name']}"] = round(c["pass_rate"], 4)
    for r in out.get("responsiveness", []):
        h[f"action_change_{r['grid']}"] = round(r["action_change"], 4)
    for m in out.get("monotone", []):
        h[f"rise_{m['name']}"] = round(m["rise"], 4)
    par = out.get("parity", {})
    if "max_abs_difference" in par:
        h["parity_max_abs_difference"] = par["max_abs_difference"]
    for engine, surv in out.get("survival", {}).items():
        for name, p in surv.get("policies", {}).items():
            h[f"survival_{engine}_{name}"] = round(p["survival_rate"], 4)
    return h


class ValidateStage:
    """Validation by sampling; see the module docstring."""

    name = "validate"
    needs = ("train",)

    def config_key(self, mission: MissionConfig) -> Any:
        # The twin (backgrounds, survival) depends on nearly the whole mission; training and
        # packaging settings do not change this stage's result (the trained policy arrives as
        # an input digest).
        return {
            "version": VERSION,
            "mission": mission.model_dump(mode="json", exclude={"train", "bundle", "downlink"}),
        }

    def run(self, ctx: StageContext) -> dict[str, Any]:
        from pipeline.training.trained import load_trained

        train_dir = ctx.inputs.get("train")
        if train_dir is None:
            raise StageError("validate: no train stage output; run the train stage first")
        from pipeline.training.ranking import seed_candidates

        candidates = seed_candidates(train_dir)
        if len(candidates) > 1:
            return summary(choose_seed(ctx.mission, Path(train_dir), candidates, ctx.out_dir,
                                       ctx.progress))
        policy = load_trained(train_dir)
        out = validate_policy(
            ctx.mission, policy, ctx.out_dir, policy_label=_label(policy), progress=ctx.progress,
        )
        return summary(out)


def _label(policy: Any) -> str:
    meaning = policy.meta.get("probability")  # what "probability" is for DQN, an LSTM
    return str(policy.path) + (f"; probability: {meaning}" if meaning else "")


def choose_seed(
    mission: MissionConfig, train_dir: Path, candidates: list[Any], out_dir: Path,
    progress: Progress | None = None,
) -> dict[str, Any]:
    """With several training seeds: gate each seed's best checkpoint, choose by the gate first,
    then survival (:mod:`pipeline.training.ranking`, the ranking ``pipeline tune`` uses).

    Each seed's full report goes to ``seeds/seed-<s>/``; the chosen seed's is copied to the
    stage dir (it is the stage's report, with a ``seeds`` table: a row per seed and why the
    choice), and its policy to ``chosen/policy.zip`` + ``meta.json``, which the bundle stage
    exports. Every seed is scored on the same background states.
    """
    import json
    import shutil

    from pipeline.training import ranking
    from pipeline.training.trained import load_trained
    from pipeline.validation.backgrounds import collect_backgrounds

    backgrounds = collect_backgrounds(mission, mission.validate_settings, progress)
    standings: dict[int, Any] = {}
    reports: dict[int, dict[str, Any]] = {}
    for c in candidates:
        policy = load_trained(train_dir / c.checkpoint)
        _log(progress, f"validate: seed {c.seed}: gating {c.checkpoint}")
        reports[c.seed] = validate_policy(
            mission, policy, out_dir / SEEDS_DIR / f"seed-{c.seed}", policy_label=_label(policy),
            backgrounds=backgrounds, progress=progress,
        )
        standings[c.seed] = ranking.standing_from_report(reports[c.seed], c.mean_return)
    chosen = ranking.choose(standings)
    why = ranking.why_chosen(chosen, standings)
    _log(progress, f"validate: chose {why}")
    by_seed = {c.seed: c for c in candidates}
    rows = []
    for seed, s in standings.items():
        rows.append({
            "seed": seed, "checkpoint": by_seed[seed].checkpoint, "gate_passed": s.gate_passed,
            "failed_checks": s.failed_checks, "checks": s.checks,
            "failed": ranking.failed_names(reports[seed]), "agent_survival": s.agent_survival,
            "rule_survival": s.rule_survival, "mean_return": s.mean_return,
            "chosen": seed == chosen,
        })
    src = out_dir / SEEDS_DIR / f"seed-{chosen}"
    for path in src.iterdir():
        if path.is_file():
            shutil.copyfile(path, out_dir / path.name)
    out = reports[chosen]
    out["seeds"] = {"rule": SEED_RULE, "chosen": chosen, "why": why, "rows": rows}
    report.write_json(out_dir, out)
    with (out_dir / report.REPORT_MD).open("a", encoding="utf-8") as f:
        f.write("\n" + "\n".join(seed_table(out["seeds"])) + "\n")
    chosen_dir = out_dir / CHOSEN_DIR
    chosen_dir.mkdir(exist_ok=True)
    ckpt = train_dir / by_seed[chosen].checkpoint
    shutil.copyfile(ckpt, chosen_dir / "policy.zip")
    meta = json.loads(ckpt.with_suffix(".json").read_text(encoding="utf-8"))
    meta["chosen"] = {"rule": SEED_RULE, "seed": chosen, "checkpoint": by_seed[chosen].checkpoint,
                      "why": why, "seeds": rows}
    (chosen_dir / "meta.json").write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n",
                                          encoding="utf-8")
    return out


#: Where :func:`choose_seed` writes each seed's report and the chosen policy.
SEEDS_DIR = "seeds"
CHOSEN_DIR = "chosen"
SEED_RULE = ("the validate gate first (passed, then fewest failed checks), then six-month "
             "survival over the rule-based policy's, then the held-out mean return")


def seed_table(seeds: dict[str, Any]) -> list[str]:
    """The report's seed section (markdown): a row per seed and why the chosen one."""
    def pct(x: float | None) -> str:
        return "n/a" if x is None else f"{100 * x:.0f} %"

    lines = ["## Seeds", "", f"Chosen: seed {seeds['chosen']} ({seeds['why']}); ranked by "
             f"{seeds['rule']}.", "",
             "| seed | checkpoint | gate | failed checks | survival agent | survival rule | "
             "mean return |", "|---|---|---|---|---|---|---|"]
    for r in seeds["rows"]:
        gate = "passed" if r["gate_passed"] else f"FAILED {r['failed_checks']}/{r['checks']}"
        failed = ", ".join(r["failed"]) or "-"
        mark = " (chosen)" if r["chosen"] else ""
        ret = "n/a" if r["mean_return"] is None else f"{r['mean_return']:.3f}"
        lines.append(f"| {r['seed']}{mark} | {r['checkpoint']} | {gate} | {failed} | "
                     f"{pct(r['agent_survival'])} | {pct(r['rule_survival'])} | {ret} |")
    return lines


def chosen_policy_dir(train_dir: Path, validate_dir: Path | None) -> Path:
    """The policy the bundle exports: the validate stage's seed choice when it made one, else
    the train stage's ``best/``."""
    if validate_dir is not None and (Path(validate_dir) / CHOSEN_DIR / "policy.zip").is_file():
        return Path(validate_dir) / CHOSEN_DIR
    return Path(train_dir)


def summary(out: dict[str, Any]) -> dict[str, Any]:
    """The runner's summary: artifacts (relative paths) and headline metrics."""
    artifacts = {"report": report.REPORT_MD, "report_json": report.REPORT_JSON}
    for grid, figs in out["figures"].items():
        for kind, rel in figs.items():
            artifacts[f"{grid}_{kind}"] = rel
    metrics: dict[str, Any] = {
        "gate": "passed" if out["gate"]["passed"] else "FAILED",
        "sanity": f"{out['headline']['sanity_passed']}/{out['headline']['sanity_total']}",
    }
    if "seeds" in out:
        metrics["seed"] = out["seeds"]["chosen"]
        metrics["seed_why"] = out["seeds"]["why"]
        artifacts["chosen_policy"] = f"{CHOSEN_DIR}/policy.zip"
    for engine, surv in out["survival"].items():
        pol = surv.get("policies", {})
        if "agent" in pol and "rule_based" in pol:
            metrics[f"survival_{engine}"] = (
                f"agent {pol['agent']['survival_rate']:.0%} vs rule "
                f"{pol['rule_based']['survival_rate']:.0%}"
            )
    return {"artifacts": artifacts, "metrics": metrics, "gate": out["gate"]}
