"""Input-space sampling: put operator-unit values into background observations, query a policy.

A policy here is any ``probs(obs[N, d]) -> [N, n_actions]`` callable over *normalised*
observations (what the twin emits): the torch training policy, the numpy flight-bundle policy
and hand-written test policies all plug in (see :func:`as_probs_fn`).

Operator features (see :data:`schemas.validate_settings.OPERATOR_FEATURES`):

* ``wheel_saturation``: every wheel's ``|wheel_speed_fraction|`` is set to the value, each wheel
  keeping the sign it had in its background state (so the largest saturation equals the value
  and spin directions stay realistic).
* ``wheel_saturation[<wheel>]``: only the named wheel is set (sign kept); the others keep their
  background speeds.
* ``battery_charge``: ``battery_charge_fraction`` is set to the value.

Values are fractions (0.35 = 35 %); each is divided by its component's normalisation scale
before it reaches the policy.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from schemas.errors import ConfigError, Problem, StageError
from schemas.specs import ObservationSpec
from schemas.validate_settings import Grid, Span

ProbsFn = Callable[[np.ndarray], np.ndarray]
#: Rows per policy call: keeps memory flat for large grids.
CHUNK = 32768
_NAMED_WHEEL = re.compile(r"^wheel_saturation\[([a-z][a-z0-9_]*)\]$")


def as_probs_fn(policy: Any) -> ProbsFn:
    """A ``probs`` callable from a policy object (anything with ``.probs``) or a callable."""
    if hasattr(policy, "probs"):
        return policy.probs
    if callable(policy):
        return policy
    raise StageError(f"validate: expected a policy with .probs(obs) or a callable, got {policy!r}")


def evaluate_probs(probs_fn: ProbsFn, obs: np.ndarray, n_actions: int) -> np.ndarray:
    """Call a policy in chunks and check its output is a probability table ``[N, n_actions]``.

    Raises:
        StageError: wrong shape, non-finite, negative, or rows that do not sum to 1.
    """
    out = []
    for start in range(0, len(obs), CHUNK):
        out.append(np.asarray(probs_fn(obs[start : start + CHUNK]), dtype=np.float64))
    probs = np.concatenate(out, axis=0) if out else np.zeros((0, n_actions))
    if probs.shape != (len(obs), n_actions):
        raise StageError(
            f"validate: policy output: expected probabilities of shape [{len(obs)}, {n_actions}], "
            f"got {list(probs.shape)}"
        )
    if not np.all(np.isfinite(probs)) or np.any(probs < -1e-9):
        raise StageError("validate: policy output holds non-finite or negative probabilities")
    sums = probs.sum(axis=1)
    if len(sums) and np.max(np.abs(sums - 1.0)) > 1e-4:
        raise StageError(
            f"validate: policy output rows must sum to 1, got sums in "
            f"[{sums.min():.6g}, {sums.max():.6g}] (hint: return softmax probabilities, not logits)"
        )
    return probs


@dataclass(frozen=True)
class Backgrounds:
    """Background states drawn from nominal twin rollouts.

    Attributes:
        obs: Normalised observations ``[B, d]``, as the policy sees them.
        eclipse: Whether each state was in eclipse ``[B]``.
    """

    obs: np.ndarray
    eclipse: np.ndarray

    def __post_init__(self) -> None:
        if self.obs.ndim != 2 or self.eclipse.shape != (len(self.obs),):
            raise StageError(
                f"validate: backgrounds: expected obs [B, d] and eclipse [B], got "
                f"{list(self.obs.shape)} and {list(self.eclipse.shape)}"
            )

    def __len__(self) -> int:
        return len(self.obs)

    def select(self, lighting: str, where: str = "validate") -> Backgrounds:
        """The sunlit, eclipsed or all states (raises StageError when none match)."""
        if lighting == "any":
            return self
        mask = self.eclipse if lighting == "eclipse" else ~self.eclipse
        if not np.any(mask):
            raise StageError(
                f"{where}: no {lighting} background state among {len(self)}; "
                "hint: lengthen validate.background_duration so rollouts cross both"
            )
        return Backgrounds(obs=self.obs[mask], eclipse=self.eclipse[mask])

    def draw(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """``n`` observations: without replacement when there are enough, else with."""
        idx = rng.choice(len(self), size=n, replace=n > len(self))
        return self.obs[idx].copy()


class InputSpace:
    """Writes operator-unit feature values into normalised observations by component name.

    Args:
        spec: The observation spec the policy was trained on.
        wheel_names: Reaction wheel names, in the order of ``wheel_speed_fraction[i]``.
    """

    def __init__(self, spec: ObservationSpec, wheel_names: Sequence[str]):
        self.spec = spec
        self.wheel_names = tuple(wheel_names)
        self.scales = np.array([c.scale for c in spec.components], dtype=np.float64)

    def columns(self, feature: str, where: str = "validate") -> np.ndarray:
        """Observation positions a feature writes.

        Raises:
            ConfigError: the feature is unknown, names an unknown wheel, or is not observed.
        """
        match = _NAMED_WHEEL.match(feature)
        try:
            if feature == "wheel_saturation":
                sl = self.spec.feature_slice("wheel_speed_fraction")
                return np.arange(sl.start, sl.stop)
            if match:
                wheel = match.group(1)
                if wheel not in self.wheel_names:
                    raise ConfigError(
                        [Problem(where, "feature", f"no reaction wheel {wheel!r}; have "
                                 f"{list(self.wheel_names)}")]
                    )
                i = self.wheel_names.index(wheel)
                return np.array([self.spec.index(f"wheel_speed_fraction[{i}]")])
            if feature == "battery_charge":
                return np.array([self.spec.index("battery_charge_fraction")])
        except KeyError as exc:
            raise ConfigError(
                [Problem(where, "feature", f"{feature!r} is not in the policy's observation "
                         f"({', '.join(self.spec.names)}); hint: add the feature to "
                         "observation.features or validate another one")]
            ) from exc
        raise ConfigError(
            [Problem(where, "feature", f"unknown feature {feature!r}; known: wheel_saturation, "
                     "wheel_saturation[<wheel name>], battery_charge")]
        )

    def apply(self, obs: np.ndarray, feature: str, values: np.ndarray, where: str = "validate"):
        """Set ``feature`` to ``values`` [fraction] (one per row of ``obs``), in place."""
        cols = self.columns(feature, where)
        values = np.asarray(values, dtype=np.float64).reshape(-1, 1)
        if feature.startswith("wheel_saturation"):
            sign = np.where(obs[:, cols] < 0, -1.0, 1.0)
            obs[:, cols] = sign * values / self.scales[cols]
        else:
            obs[:, cols] = values / self.scales[cols]
        return obs

    def apply_region(
        self, obs: np.ndarray, region: Mapping[str, Span], rng: np.random.Generator, where: str
    ) -> np.ndarray:
        """Draw every region feature uniformly in its span (one value per row), in place."""
        for feature, span in region.items():
            self.apply(obs, feature, rng.uniform(span.low, span.high, size=len(obs)), where)
        return obs


@dataclass(frozen=True)
class GridResult:
    """A policy sampled over a 2-D grid.

    Attributes:
        grid: The grid settings.
        x: [fraction] Grid values along x ``[nx]``.
        y: [fraction] Grid values along y ``[ny]``.
        probs: Mean action probabilities over the backgrounds ``[ny, nx, n_actions]``.
        sampled: One action sampled from the stochastic policy per cell ``[ny, nx]``
            (a random background's distribution, so it samples the cell's mixture).
        n_backgrounds: Background states averaged per cell.
    """

    grid: Grid
    x: np.ndarray
    y: np.ndarray
    probs: np.ndarray
    sampled: np.ndarray
    n_backgrounds: int

    @property
    def argmax(self) -> np.ndarray:
        """The most probable action of each cell ``[ny, nx]`` (of the mean probabilities)."""
        return np.argmax(self.probs, axis=-1)


def grid_observations(
    space: InputSpace, grid: Grid, backgrounds: Backgrounds, per_cell: int, seed: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.random.Generator]:
    """Every grid cell over the same ``per_cell`` backgrounds (common random numbers).

    Returns:
        ``(obs [ny * nx * B, d] cell-major, x values [nx], y values [ny], the generator)``;
        row ``((iy * nx) + ix) * B + b`` is cell ``(iy, ix)`` on background ``b``.
    """
    rng = np.random.default_rng(seed)
    where = f"validate.grids[{grid.name}]"
    base = backgrounds.select(grid.lighting, where).draw(per_cell, rng)  # [B, d]
    xs = np.linspace(grid.x.low, grid.x.high, grid.x.points)
    ys = np.linspace(grid.y.low, grid.y.high, grid.y.points)
    ny, nx, B = len(ys), len(xs), len(base)
    obs = np.tile(base, (ny * nx, 1))
    space.apply(obs, grid.x.feature, np.repeat(np.tile(xs, ny), B), where)
    space.apply(obs, grid.y.feature, np.repeat(np.repeat(ys, nx), B), where)
    return obs, xs, ys, rng


def sample_grid(
    probs_fn: ProbsFn,
    space: InputSpace,
    grid: Grid,
    backgrounds: Backgrounds,
    per_cell: int,
    n_actions: int,
    seed: int,
) -> GridResult:
    """Evaluate a policy on every grid cell, each over the same ``per_cell`` backgrounds.

    The same background states fill every cell (common random numbers), so differences between
    cells come from the two grid features alone; the same seed gives the same states to every
    policy compared.
    """
    obs, xs, ys, rng = grid_observations(space, grid, backgrounds, per_cell, seed)
    ny, nx = len(ys), len(xs)
    B = len(obs) // (ny * nx)
    probs = evaluate_probs(probs_fn, obs, n_actions).reshape(ny, nx, B, n_actions)
    pick = rng.integers(0, B, size=(ny, nx))
    chosen = np.take_along_axis(probs, pick[:, :, None, None], axis=2)[:, :, 0, :]
    u = rng.random((ny, nx, 1))
    sampled = np.minimum((np.cumsum(chosen, axis=-1) < u).sum(axis=-1), n_actions - 1)
    return GridResult(
        grid=grid, x=xs, y=ys, probs=probs.mean(axis=2), sampled=sampled, n_backgrounds=B
    )


def sample_region(
    space: InputSpace,
    backgrounds: Backgrounds,
    region: Mapping[str, Span],
    lighting: str,
    n: int,
    rng: np.random.Generator,
    where: str,
) -> np.ndarray:
    """``n`` observations: random backgrounds with each region feature drawn in its span."""
    obs = backgrounds.select(lighting, where).draw(n, rng)
    return space.apply_region(obs, region, rng, where)


def resolve_action(name: str, action_names: Sequence[str], kinds: Sequence[str], where: str) -> int:
    """Index of an action given by name or, failing that, by a unique kind.

    Raises:
        ConfigError: no action has that name or kind, or several share the kind.
    """
    if name in action_names:
        return list(action_names).index(name)
    matches = [i for i, k in enumerate(kinds) if k == name]
    if len(matches) == 1:
        return matches[0]
    reason = "several actions have that kind" if matches else "no action has that name or kind"
    raise ConfigError(
        [Problem(where, "action", f"{name!r}: {reason}; actions: {list(action_names)}")]
    )
