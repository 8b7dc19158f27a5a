"""The clear-cut checks: sanity cases, responsiveness, monotone response, randomised weights.

Every check returns a plain JSON-able dict with a ``passed`` flag and the numbers behind it;
:mod:`pipeline.validation.report` turns failures into gate reasons.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from pipeline.validation.sampling import (
    Backgrounds,
    GridResult,
    InputSpace,
    ProbsFn,
    evaluate_probs,
    resolve_action,
    sample_region,
)
from schemas.validate_settings import MonotoneCheck, SanityCase

if TYPE_CHECKING:
    from schemas.mission import MissionConfig


def sanity_case(
    probs_fn: ProbsFn,
    space: InputSpace,
    backgrounds: Backgrounds,
    case: SanityCase,
    action_names: Sequence[str],
    action_kinds: Sequence[str],
    seed: int,
    rule_based: ProbsFn | None = None,
) -> dict[str, Any]:
    """Sample a case's region and measure how often the policy does (not do) the action.

    ``rule_based`` (see :func:`rule_based_probs`) is scored on the same states, ungated.

    Returns:
        ``{"name", "action", "mode" (expect|forbid), "min_probability", "min_pass_rate",
        "samples", "pass_rate", "mean_probability" (of the named action), "passed",
        "rule_based_pass_rate" (None without ``rule_based``)}``.
    """
    where = f"validate.sanity_cases[{case.name}]"
    name = case.expect if case.expect is not None else str(case.forbid)  # schema: one is set
    a = resolve_action(name, action_names, action_kinds, where)
    rng = np.random.default_rng(seed)
    obs = sample_region(space, backgrounds, case.region, case.lighting, case.samples, rng, where)

    def rate_of(probs: ProbsFn) -> tuple[float, np.ndarray]:
        p = evaluate_probs(probs, obs, len(action_names))[:, a]
        ok = p >= case.min_probability if case.expect is not None else 1.0 - p >= case.min_probability
        return float(np.mean(ok)), p

    rate, p = rate_of(probs_fn)
    return {
        "name": case.name,
        "action": action_names[a],
        "mode": "expect" if case.expect is not None else "forbid",
        "lighting": case.lighting,
        "region": {k: [v.low, v.high] for k, v in case.region.items()},
        "min_probability": case.min_probability,
        "min_pass_rate": case.min_pass_rate,
        "samples": int(len(p)),
        "pass_rate": rate,
        "mean_probability": float(np.mean(p)),
        "passed": bool(rate >= case.min_pass_rate),
        "rule_based_pass_rate": None if rule_based is None else rate_of(rule_based)[0],
    }


def rule_based_probs(mission: MissionConfig) -> ProbsFn | None:
    """The mission's rule-based policy as a function of observations (one-hot probabilities),
    the reference each sanity case is also scored on: a case the operator's own rule fails is
    asking for more than the rule does, which the report should say.

    The state is rebuilt from the observation: battery charge and wheel speeds (needed), body
    rates (zero when not observed), lighting from ``sun_B`` or ``eclipse`` (one is needed), and
    the mode is the idle one, so the rule's hysteresis does not apply. None when the
    observation lacks what the rule reads.
    """
    from twin.baselines import rule_based_policy
    from twin.plant import Plant
    from twin.state import BatchState

    spec = mission.observation_spec
    features = {c.feature for c in spec.components}
    if not {"battery_charge_fraction", "wheel_speed_fraction"} <= features or not (
        features & {"sun_B", "eclipse"}
    ):
        return None
    plant = Plant.from_mission(mission)
    rule = rule_based_policy(mission)
    scale = np.array([c.scale for c in spec.components])
    n_actions = len(mission.actions)

    def probs(obs: np.ndarray) -> np.ndarray:
        raw = np.asarray(obs, dtype=np.float64) * scale
        b = BatchState.zeros(len(raw), plant.n_wheels)
        b.charge_J[:] = raw[:, spec.feature_slice("battery_charge_fraction")][:, 0] * plant.capacity_J
        b.wheel_speeds[:] = raw[:, spec.feature_slice("wheel_speed_fraction")] * plant.wheel_max_speed
        if "omega_BN_B" in features:
            b.omega_B[:] = raw[:, spec.feature_slice("omega_BN_B")]
        if "sun_B" in features:
            b.sunlit[:] = np.linalg.norm(raw[:, spec.feature_slice("sun_B")], axis=1) > 0.5
        else:
            b.sunlit[:] = raw[:, spec.feature_slice("eclipse")][:, 0] < 0.5
        b.action[:] = rule.i_drift
        return np.eye(n_actions)[rule.act_batch(b, plant)]

    return probs


def monotone_response(
    probs_fn: ProbsFn,
    space: InputSpace,
    backgrounds: Backgrounds,
    check: MonotoneCheck,
    action_names: Sequence[str],
    action_kinds: Sequence[str],
    n_backgrounds: int,
    seed: int,
) -> dict[str, Any]:
    """Sweep one feature and measure how far p(action) rises in the ``toward`` direction.

    The same backgrounds (and the same draws of the held region features) are used at every
    sweep point. ``rise`` = mean p over the last quarter of the sweep minus the first quarter,
    taken in the ``toward`` direction; ``largest_drop`` is the biggest step against it.
    """
    where = f"validate.monotone[{check.name}]"
    a = resolve_action(check.action, action_names, action_kinds, where)
    rng = np.random.default_rng(seed)
    base = sample_region(
        space, backgrounds, check.region, check.lighting, n_backgrounds, rng, where
    )
    values = np.linspace(check.low, check.high, check.points)
    obs = np.tile(base, (len(values), 1))
    space.apply(obs, check.sweep, np.repeat(values, len(base)), where)
    p = evaluate_probs(probs_fn, obs, len(action_names))[:, a].reshape(len(values), len(base))
    curve = p.mean(axis=1)
    along = curve if check.toward == "high" else curve[::-1]
    q = max(1, len(along) // 4)
    rise = float(np.mean(along[-q:]) - np.mean(along[:q]))
    steps = np.diff(along)
    return {
        "name": check.name,
        "action": action_names[a],
        "sweep": check.sweep,
        "toward": check.toward,
        "lighting": check.lighting,
        "values": values.tolist(),
        "mean_probability": curve.tolist(),
        "rise": rise,
        "largest_drop": float(max(0.0, -steps.min())) if len(steps) else 0.0,
        "margin": check.margin,
        "passed": bool(rise >= check.margin),
    }


def total_variation(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """Total-variation distance between probability rows (0 = same, 1 = disjoint)."""
    return 0.5 * np.abs(p - q).sum(axis=-1)


def responsiveness(result: GridResult, action_names: Sequence[str], minimum: float) -> dict:
    """How much the chosen action changes across a grid (an always-drift policy scores 0).

    ``action_change`` is the fraction of cells whose argmax differs from the grid's most common
    argmax; ``probability_spread`` the mean total-variation distance of the cells' probabilities
    from the grid's mean probabilities.
    """
    arg = result.argmax
    counts = np.bincount(arg.ravel(), minlength=len(action_names))
    modal = int(np.argmax(counts))
    change = float(np.mean(arg != modal))
    mean_p = result.probs.reshape(-1, result.probs.shape[-1]).mean(axis=0)
    spread = float(np.mean(total_variation(result.probs, mean_p)))
    return {
        "grid": result.grid.name,
        "modal_action": action_names[modal],
        "action_share": {n: float(c / arg.size) for n, c in zip(action_names, counts, strict=True)},
        "action_change": change,
        "probability_spread": spread,
        "min_action_change": minimum,
        "passed": bool(change >= minimum),
    }


def compare_grids(trained: GridResult, other: GridResult, minimum: float) -> dict[str, Any]:
    """How different two policies' maps of one grid look (trained vs randomised weights)."""
    tv = total_variation(trained.probs, other.probs)
    return {
        "grid": trained.grid.name,
        "mean_total_variation": float(np.mean(tv)),
        "argmax_disagreement": float(np.mean(trained.argmax != other.argmax)),
        "min_difference": minimum,
        "passed": bool(np.mean(tv) >= minimum),
    }


def randomized_probs(policy: Any, seed: int) -> ProbsFn | None:
    """The same network with freshly initialised weights, or None when it has no weights.

    Handles the torch training policy (:class:`pipeline.training.trained.TrainedPolicy`: every layer's
    ``reset_parameters`` under a fixed torch seed, on a deep copy) and numpy MLPs with
    ``hidden``/``logits`` weights (:class:`pipeline.training.trained.NumpyMlp`: PyTorch's default
    uniform(+-1/sqrt(fan_in)) draw). Hand-written policies have no weights: None.
    """
    if hasattr(policy, "randomized"):  # a TrainedPolicy of any algorithm knows its network
        return policy.randomized(seed)
    model = getattr(policy, "model", None)
    if model is not None and hasattr(model, "policy"):
        import torch

        from pipeline.training.reinit import reinitialised

        net = reinitialised(model.policy, seed)

        def probs(obs: np.ndarray) -> np.ndarray:
            with torch.no_grad():
                x = torch.as_tensor(np.asarray(obs, dtype=np.float32))
                return net.get_distribution(x).distribution.probs.numpy().astype(np.float64)

        return probs
    if hasattr(policy, "hidden") and hasattr(policy, "logits"):
        rng = np.random.default_rng(seed)

        def fresh(w: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            bound = 1.0 / np.sqrt(w.shape[1])
            return rng.uniform(-bound, bound, w.shape), rng.uniform(-bound, bound, b.shape)

        clone = copy.copy(policy)
        hidden = tuple(fresh(w, b) for w, b in policy.hidden)
        logits = fresh(*policy.logits)
        try:
            clone = type(policy)(hidden=hidden, logits=logits, activation=policy.activation)
        except TypeError:
            return None
        return clone.probs
    return None


def parity(
    reference: ProbsFn, exported: ProbsFn, obs: np.ndarray, n_actions: int, tolerance: float
) -> dict[str, Any]:
    """Largest probability difference between the training and the exported policy on ``obs``.

    A broken export (wrong weights, a transposed layer) or a misaligned translator (features in
    the wrong order) shows up here as a large difference, on the ground instead of on orbit.
    """
    p = evaluate_probs(reference, obs, n_actions)
    q = evaluate_probs(exported, obs, n_actions)
    diff = np.abs(p - q)
    worst = int(np.argmax(diff.max(axis=1))) if len(diff) else 0
    return {
        "states": int(len(obs)),
        "max_abs_difference": float(diff.max()) if diff.size else 0.0,
        "mean_abs_difference": float(diff.mean()) if diff.size else 0.0,
        "argmax_disagreement": float(np.mean(p.argmax(1) != q.argmax(1))) if len(p) else 0.0,
        "worst_state": worst,
        "tolerance": tolerance,
        "passed": bool(diff.size == 0 or diff.max() <= tolerance),
    }
