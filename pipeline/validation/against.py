"""Fly an agent trained on one mission against another mission's twin (generic vs tailored).

The agent's observation and actions map onto the target mission **by name**:

- Observation: the target's twin emits the agent's features, in the agent's order and with the
  agent's scales (so the agent sees what its own mission's observer would have shown it). A
  feature the target's own file does not observe is still computed by its twin from the true
  state (listed as ``observation_added``: on orbit, the target's telemetry would have to
  provide it). A component that does not exist on the target (a fourth wheel on a three-wheel
  spacecraft) does not map.
- Actions: every action of the agent must exist on the target under the same name and kind;
  the target's own version of it flies (its pointing, its panel). Target actions the agent does
  not have get probability 0 (``actions_unused``).

Anything that does not map is refused with a :class:`~schemas.errors.StageError` naming it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from pipeline.validation.sampling import as_probs_fn
from schemas.errors import StageError
from schemas.features import FEATURES, FeatureConfig, Observation

if TYPE_CHECKING:
    from schemas.mission import MissionConfig
    from schemas.specs import ObservationSpec


@dataclass(frozen=True)
class Mapped:
    """An agent adapted to a target mission: pass ``mission`` and ``policy`` to
    :func:`pipeline.stages.validate.validate_policy`; ``info`` goes into the report."""

    mission: MissionConfig
    policy: Any
    info: dict[str, Any]


class MappedPolicy:
    """The agent's probabilities over the target's actions (0 for actions it does not have)."""

    def __init__(self, probs_fn, obs_spec, action_names, columns: np.ndarray, n_target: int):
        self._probs = probs_fn
        self.obs_spec = obs_spec
        self.action_names = action_names
        self._columns = columns
        self._n = n_target

    def probs(self, obs: np.ndarray) -> np.ndarray:
        p = np.asarray(self._probs(obs), dtype=np.float64)
        out = np.zeros((p.shape[0], self._n))
        out[:, self._columns] = p
        return out


def agent_specs(policy: Any) -> tuple[ObservationSpec, tuple[str, ...], tuple[str, ...] | None]:
    """The agent's observation spec, action names and (when known) action kinds.

    Takes a trained policy (``.obs_spec``, ``.action_names``) or a flight bundle
    (``.observation_spec``, ``.action_spec``).
    """
    if hasattr(policy, "action_spec") and hasattr(policy, "observation_spec"):
        acts = policy.action_spec.actions
        return (policy.observation_spec, tuple(a.name for a in acts),
                tuple(a.kind for a in acts))
    spec, names = getattr(policy, "obs_spec", None), getattr(policy, "action_names", None)
    if spec is None or names is None:
        raise StageError(f"--agent: {policy!r} carries no observation spec and action names")
    return spec, tuple(names), None


def map_onto(
    target: MissionConfig,
    policy: Any,
    *,
    trained_on: str,
    obs_spec: ObservationSpec | None = None,
    action_names: tuple[str, ...] | None = None,
    action_kinds: tuple[str, ...] | None = None,
) -> Mapped:
    """Adapt ``policy`` (trained on mission ``trained_on``) to fly ``target``'s twin.

    ``obs_spec``, ``action_names`` and ``action_kinds`` default to what ``policy`` carries
    (:func:`agent_specs`); ``policy.probs`` (or ``policy`` itself) gives the probabilities.

    Raises:
        StageError: a feature, component or action of the agent that the target lacks.
    """
    if obs_spec is None or action_names is None:
        obs_spec, action_names, action_kinds = agent_specs(policy)
    where = f"agent trained on {trained_on!r} flown on mission {target.name!r}"
    problems: list[str] = []

    features: list[FeatureConfig] = []
    for comp in obs_spec.components:
        if comp.feature not in FEATURES:
            problems.append(f"observation feature {comp.feature!r} is not one the twin emits")
        elif not any(f.name == comp.feature for f in features):
            # The scale is already SI (from a validated spec): no unit to parse.
            features.append(FeatureConfig.model_construct(name=comp.feature, scale=comp.scale))
    if problems:
        raise StageError(f"{where}: does not map: " + "; ".join(problems))
    mission = target.model_copy(update={"observation": Observation(features=tuple(features))})
    emitted = mission.observation_spec.names
    missing = [n for n in obs_spec.names if n not in emitted]
    extra = [n for n in emitted if n not in obs_spec.names]
    if missing:
        problems.append(
            f"observation {missing} has no counterpart (mission {target.name!r} has "
            f"{len(target.reaction_wheels)} reaction wheels)" if all(
                n.startswith("wheel_speed_fraction[") for n in missing)
            else f"observation {missing} has no counterpart on mission {target.name!r}"
        )
    if extra:
        problems.append(
            f"mission {target.name!r} emits {extra} the agent never saw (mission "
            f"{target.name!r} has {len(target.reaction_wheels)} reaction wheels)"
            if all(n.startswith("wheel_speed_fraction[") for n in extra)
            else f"mission {target.name!r} emits {extra} the agent never saw"
        )

    target_actions = {a.name: a.kind for a in target.actions}
    for i, name in enumerate(action_names):
        if name not in target_actions:
            problems.append(
                f"action {name!r} does not exist on mission {target.name!r} "
                f"(its actions: {list(target_actions)})"
            )
        elif action_kinds is not None and action_kinds[i] != target_actions[name]:
            problems.append(
                f"action {name!r} is a {action_kinds[i]} on the agent's mission but a "
                f"{target_actions[name]} on mission {target.name!r}"
            )
    if problems:
        raise StageError(f"{where}: does not map: " + "; ".join(problems))

    own = {f.name for f in target.observation.features}
    target_names = [a.name for a in target.actions]
    columns = np.array([target_names.index(n) for n in action_names], dtype=np.int64)
    # A flight bundle's probabilities come from its numpy policy.
    source = policy.policy if hasattr(policy, "action_spec") else policy
    mapped = MappedPolicy(as_probs_fn(source), mission.observation_spec,
                          tuple(target_names), columns, len(target_names))
    info = {
        "trained_on": trained_on,
        "flown_on": target.name,
        "observation_added": [f.name for f in features if f.name not in own],
        "observation_rescaled": [
            f.name for f in features for g in target.observation.features
            if g.name == f.name and not np.isclose(g.scale, f.scale)
        ],
        "actions_unused": [n for n in target_names if n not in action_names],
    }
    return Mapped(mission=mission, policy=mapped, info=info)
