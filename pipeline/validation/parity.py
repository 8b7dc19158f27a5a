"""Numpy-vs-torch parity: the exported flight-bundle policy against the training policy.

The same validation states (every grid cell over its backgrounds, plus the raw backgrounds)
run through both policies; the report holds the largest probability difference. A recurrent
policy is also compared along sequences of those states (in their order), its state carried. The bundle's
inputs are matched to the training observation **by component name**, so an export whose
``observation_names`` disagree with its weights (a misaligned translator) or whose weights are
wrong shows up as a large difference here, not on orbit.

Callers: the validate stage (when a bundle dir is given), the bundle stage after it exports,
and ``pipeline validate --bundle``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.validation.checks import parity
from pipeline.validation.sampling import ProbsFn
from schemas.errors import StageError

BACKGROUNDS_FILE = "backgrounds.npz"


def reorder(
    probs_fn: ProbsFn, from_names: Sequence[str], to_names: Sequence[str], where: str
) -> ProbsFn:
    """Wrap a policy that takes inputs in ``to_names`` order so it accepts ``from_names`` order.

    Raises:
        StageError: the two name lists are not the same set.
    """
    from_names, to_names = list(from_names), list(to_names)
    if sorted(from_names) != sorted(to_names):
        missing = sorted(set(to_names) - set(from_names))
        extra = sorted(set(from_names) - set(to_names))
        raise StageError(
            f"{where}: observation_names: the bundle expects {to_names}, the training policy "
            f"{from_names} (missing {missing}, unexpected {extra})"
        )
    idx = np.array([from_names.index(n) for n in to_names])
    if np.array_equal(idx, np.arange(len(idx))):
        return probs_fn
    return lambda obs: probs_fn(np.asarray(obs)[:, idx])


def export_parity(
    reference: ProbsFn,
    reference_names: Sequence[str],
    reference_actions: Sequence[str],
    exported: Any,
    states: np.ndarray,
    tolerance: float,
    where: str = "bundle",
) -> dict[str, Any]:
    """Compare an exported policy (``.probs``, ``.observation_names``, ``.action_names``).

    Returns:
        The :func:`pipeline.validation.checks.parity` dict plus the names compared.

    Raises:
        StageError: the exported policy names other actions or other inputs.
    """
    actions = tuple(getattr(exported, "action_names", reference_actions))
    if actions != tuple(reference_actions):
        raise StageError(
            f"{where}: action_names: the bundle has {list(actions)}, the training policy "
            f"{list(reference_actions)}; the actions must match in order"
        )
    names = tuple(getattr(exported, "observation_names", reference_names))
    fn = reorder(exported.probs, reference_names, names, where)
    result = parity(reference, fn, states, len(actions), tolerance)
    result["observation_names"] = list(names)
    result["reordered"] = list(names) != list(reference_names)
    if getattr(exported, "recurrent", None) is not None or hasattr(reference, "sequences"):
        # A recurrent policy: also along sequences of the states, the state carried.
        from pipeline.training.recurrent import sequence_parity

        seq = sequence_parity(reference, exported, states, tolerance, reference_names)
        result["sequences"] = seq
        result["max_abs_difference"] = max(result["max_abs_difference"],
                                           seq["max_abs_difference"])
        result["passed"] = bool(result["passed"] and seq["passed"])
    return result


def saved_states(validate_dir: str | Path) -> np.ndarray:
    """The validation states a finished validate stage saved (for the bundle stage)."""
    path = Path(validate_dir) / BACKGROUNDS_FILE
    try:
        with np.load(path, allow_pickle=False) as data:
            return np.asarray(data["parity_states"], dtype=np.float64)
    except FileNotFoundError as exc:
        raise StageError(f"{path}: missing; run the validate stage first") from exc
    except (KeyError, ValueError, OSError) as exc:
        raise StageError(f"{path}: unreadable or without parity_states: {exc}") from exc


def check_bundle(
    bundle_path: str | Path,
    train_dir: str | Path,
    validate_dir: str | Path,
    tolerance: float = 1e-4,
) -> dict[str, Any]:
    """Load a bundle and the trained policy, compare them on the saved validation states.

    Raises:
        BundleError: the bundle does not load (from :func:`flight_bundle.bundle.load_bundle`).
        StageError: no trained policy, no saved states, or mismatched names.
    """
    from flight_bundle.bundle import load_bundle
    from pipeline.training.trained import load_trained

    bundle = load_bundle(bundle_path)
    trained = load_trained(train_dir)
    return export_parity(
        trained.probs,
        trained.obs_spec.names,
        trained.action_names,
        bundle.policy,
        saved_states(validate_dir),
        tolerance,
        where=str(bundle_path),
    )
