"""Integrated gradients over a ``probs`` policy, summed per operator feature.

For an observation ``x``, a baseline ``x'`` and an action ``a``, the attribution of component
``i`` is ``(x_i - x'_i) * integral_0^1 d p_a(x' + t (x - x')) / d x_i dt`` (Sundararajan et al.,
2017). The components' attributions add up to ``p_a(x) - p_a(x')`` (completeness), so each
operator feature's share of the change in probability is exact up to the quadrature; the
remainder is reported as ``completeness_gap``.

The gradient is taken by central differences through the policy's own ``probs`` (one batched
call per observation), so the same code explains the flight bundle's numpy policy, the torch
training policy in the validate stage, and hand-written test policies. The integral uses
Gauss-Legendre nodes on [0, 1], refined (more segments of the path) for a state whose
attributions miss the change in probability by more than :data:`GAP_TOL`: a trained policy's
softmax can switch within a few per cent of the path. Components the baseline holds at the observed value are not
perturbed (their attribution is zero by construction).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from pipeline.explain.baseline import HealthyBaseline
from pipeline.explain.groups import FeatureGroup, feature_groups, readings
from schemas.errors import StageError
from schemas.specs import ObservationSpec

ProbsFn = Callable[[np.ndarray], np.ndarray]
#: Quadrature nodes along the path from the baseline to the observation.
STEPS = 24
#: Largest accepted completeness gap (probability); beyond it the path is refined.
GAP_TOL = 0.01
#: The refinement: (segments, Gauss-Legendre nodes per segment), tried in order while a
#: state's gap exceeds GAP_TOL (a trained policy's softmax can switch within a few per cent
#: of the path, which a single set of nodes steps over).
REFINE = ((1, STEPS), (8, 12), (32, 12), (128, 8))
#: Central-difference step, in normalised observation units.
STEP = 1e-3
#: Rows per policy call.
CHUNK = 65536


def integrated_gradients(
    probs_fn: ProbsFn,
    x: np.ndarray,
    baseline: np.ndarray,
    *,
    steps: int = STEPS,
    segments: int = 1,
    h: float = STEP,
) -> np.ndarray:
    """Attributions of every action's probability to every input component.

    Args:
        probs_fn: ``probs(obs[N, d]) -> [N, n_actions]``.
        x: Observations ``[n, d]`` (or one ``(d,)``).
        baseline: Baselines, same shape as ``x``.
        steps: Gauss-Legendre nodes per segment of the path.
        segments: Equal segments the path is split into (composite quadrature).
        h: Central-difference step.

    Returns:
        ``[n, n_actions, d]`` (or ``[n_actions, d]`` for one observation).

    Raises:
        StageError: shapes disagree, or the policy returns something that is not ``[N, A]``.
    """
    x = np.asarray(x, dtype=np.float64)
    baseline = np.asarray(baseline, dtype=np.float64)
    single = x.ndim == 1
    X, B = np.atleast_2d(x), np.atleast_2d(baseline)
    if X.shape != B.shape:
        raise StageError(f"explain: observation {X.shape} and baseline {B.shape} differ in shape")
    n, d = X.shape
    delta = X - B
    active = np.flatnonzero(np.any(delta != 0.0, axis=0))
    nodes, weights = np.polynomial.legendre.leggauss(steps)
    lo = np.arange(segments)[:, None] / segments
    t = (lo + 0.5 * (nodes + 1.0) / segments).ravel()
    w = np.tile(0.5 * weights / segments, segments)
    steps = len(t)
    k = len(active)
    probe = np.asarray(probs_fn(X[:1]), dtype=np.float64)
    if probe.ndim != 2 or probe.shape[0] != 1:
        raise StageError(f"explain: policy output: expected [1, n_actions], got {probe.shape}")
    A = probe.shape[1]
    out = np.zeros((n, A, d))
    if k == 0:
        return out[0] if single else out
    E = np.zeros((k, d))
    E[np.arange(k), active] = h
    block = max(1, CHUNK // (steps * 2 * k))
    for j in range(0, n, block):
        # Rows: observation, node, sign (+h, -h), perturbed column.
        dj = delta[j : j + block]
        pts = B[j : j + block, None, :] + t[None, :, None] * dj[:, None, :]  # [b, s, d]
        rows = np.stack([pts[:, :, None, :] + E, pts[:, :, None, :] - E], axis=2)
        P = np.asarray(probs_fn(rows.reshape(-1, d)), dtype=np.float64)
        P = P.reshape(len(dj), steps, 2, k, A)
        grad = (P[:, :, 0] - P[:, :, 1]) / (2.0 * h)  # [b, s, k, A]
        out[j : j + block][:, :, active] = (
            np.einsum("s,bska->bak", w, grad) * dj[:, None, active]
        )
    return out[0] if single else out


def complete_gradients(
    probs_fn: ProbsFn, x: np.ndarray, baseline: np.ndarray, *,
    refine: tuple[tuple[int, int], ...] = REFINE, tol: float = GAP_TOL,
) -> tuple[np.ndarray, np.ndarray]:
    """Integrated gradients refined per state until complete to ``tol``.

    Each state starts with the first ``(segments, nodes)`` of ``refine``; a state whose
    attributions miss ``p(x) - p(baseline)`` by more than ``tol`` (any action) is computed
    again with the next, finer quadrature.

    Returns:
        ``(attributions [n, n_actions, d], completeness gap [n])`` (the largest over actions).
    """
    X = np.atleast_2d(np.asarray(x, dtype=np.float64))
    B = np.atleast_2d(np.asarray(baseline, dtype=np.float64))
    change = (np.asarray(probs_fn(X), dtype=np.float64)
              - np.asarray(probs_fn(B), dtype=np.float64))
    attr = np.zeros((*change.shape, X.shape[1]))
    gap = np.full(len(X), np.inf)
    todo = np.arange(len(X))
    for segments, nodes in refine:
        if not len(todo):
            break
        a = integrated_gradients(probs_fn, X[todo], B[todo], steps=nodes, segments=segments)
        attr[todo] = a
        gap[todo] = np.abs(change[todo] - a.sum(axis=2)).max(axis=1)
        todo = todo[gap[todo] > tol]
    return attr, gap


@dataclass(frozen=True)
class GroupAttribution:
    """One operator feature's share of a recommendation.

    Attributes:
        key: Group key (``battery``, ``wheel[rw_x]``...).
        label: Operator label.
        value: Attribution to the recommended action's probability (signed; positive pushed
            toward the action).
        reading: What the feature read in operator units.
        baseline_reading: What it reads in the healthy baseline.
    """

    key: str
    label: str
    value: float
    reading: str
    baseline_reading: str


@dataclass(frozen=True)
class Explanation:
    """Why the policy recommended an action, against the healthy baseline.

    Attributes:
        action: The explained action.
        probability: Its probability at the observation.
        baseline_probability: Its probability in the healthy baseline.
        groups: Per operator feature, largest ``|value|`` first.
        completeness_gap: ``probability - baseline_probability - sum(values)``.
    """

    action: str
    probability: float
    baseline_probability: float
    groups: tuple[GroupAttribution, ...]
    completeness_gap: float

    def top(self, n: int = 3) -> tuple[GroupAttribution, ...]:
        """The ``n`` features that moved the recommendation most."""
        return self.groups[:n]


def group_sums(attr: np.ndarray, groups: Sequence[FeatureGroup]) -> np.ndarray:
    """Sum component attributions ``[..., d]`` per group -> ``[..., len(groups)]``."""
    return np.stack([attr[..., list(g.columns)].sum(axis=-1) for g in groups], axis=-1)


def explain(
    probs_fn: ProbsFn,
    spec: ObservationSpec,
    action_names: Sequence[str],
    obs: np.ndarray,
    *,
    action: str | None = None,
    baseline: HealthyBaseline | None = None,
    wheel_names: Sequence[str] = (),
    refine: tuple[tuple[int, int], ...] = REFINE,
) -> Explanation:
    """Explain one recommendation from its (normalised, downlinked) observation.

    Args:
        probs_fn: The policy (the flight bundle's ``NumpyPolicy.probs``).
        spec: Its observation spec.
        action_names: Its actions, in order.
        obs: The observation ``(d,)``.
        action: The action to explain (default: the most probable one).
        baseline: The healthy baseline (default: :class:`HealthyBaseline`).
        wheel_names: Reaction wheel names for the labels.
        refine: The quadratures tried until the attribution is complete (:data:`REFINE`).

    Raises:
        StageError: the observation's length or the action is not the policy's.
    """
    x = np.asarray(obs, dtype=np.float64)
    if x.shape != (spec.size,):
        raise StageError(f"explain: observation: expected {spec.size} values "
                         f"({', '.join(spec.names[:4])}, ...), got shape {x.shape}")
    if not np.all(np.isfinite(x)):
        raise StageError("explain: observation holds non-finite values")
    base_state = (baseline or HealthyBaseline()).state(spec, x)
    p = np.asarray(probs_fn(np.stack([x, base_state])), dtype=np.float64)
    if action is None:
        a = int(np.argmax(p[0]))
    elif action in action_names:
        a = list(action_names).index(action)
    else:
        raise StageError(f"explain: no action {action!r}; the policy has {list(action_names)}")
    attr = complete_gradients(probs_fn, x, base_state, refine=refine)[0][0, a]
    groups = feature_groups(spec, wheel_names)
    sums = group_sums(attr, groups)
    now, then = readings(spec, x, wheel_names), readings(spec, base_state, wheel_names)
    items = sorted(
        (GroupAttribution(g.key, g.label, float(v), now[g.key], then[g.key])
         for g, v in zip(groups, sums, strict=True)),
        key=lambda item: -abs(item.value),
    )
    gap = float(p[0, a] - p[1, a] - attr.sum())
    return Explanation(action_names[a], float(p[0, a]), float(p[1, a]), tuple(items), gap)
