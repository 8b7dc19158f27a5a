"""Validation of a ready update before it is trusted: schema, shapes, then a dry run.

:func:`build_changes` parses an update's files into the :class:`Changes` it would make to the
runtime, checking them structurally: schema, observation and action names against the
bundle's specs, finite weights (:class:`NumpyPolicy` refuses others), known actions.
:func:`dry_run` then runs the new part on the recent telemetry the runtime has seen
(:class:`RecentTelemetry`) plus ``limits.dry_run_samples`` observations sampled in [-1, 1]:
outputs finite, probabilities that sum to one, and a new translator that accepts at least one
recent record.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields, replace

import numpy as np
from pydantic import ValidationError

from flight_bundle.bundle import Bundle
from flight_bundle.inference import NumpyPolicy, check_shapes
from flight_bundle.npz import read_arrays
from flight_bundle.runtime import RuntimeParts
from flight_bundle.translator import Translator
from schemas.bundle import AuthoritySettings, DownlinkConfig, PolicyMeta
from schemas.errors import PipelineError, TelemetryError, UpdateError
from schemas.telemetry import TranslatorConfig
from schemas.update import (
    ActionPhase,
    Approval,
    ApprovalFile,
    ApprovalSettings,
    RuntimeConfigUpdate,
    UpdateLimits,
)

#: Largest deviation from 1 allowed in a row of action probabilities.
PROBABILITY_SUM_TOLERANCE = 1e-6


@dataclass(frozen=True)
class Changes:
    """What an update changes in the runtime; a part left None stays as it is.

    Attributes:
        policy: A new policy.
        translator: A new telemetry translator.
        authority: New authority settings.
        downlink: New downlink settings.
        approvals: New approval settings (operators' keys, bounds).
        limits: New limits of the update system itself (not a runtime part).
        phases: The phase and evidence of each action an authority update names (not a
            runtime part: acknowledged in the downlink for the audit).
    """

    policy: NumpyPolicy | None = None
    translator: Translator | None = None
    authority: AuthoritySettings | None = None
    downlink: DownlinkConfig | None = None
    approvals: ApprovalSettings | None = None
    limits: UpdateLimits | None = None
    phases: dict[str, ActionPhase] | None = None

    @property
    def empty(self) -> bool:
        """True when nothing would change."""
        return all(getattr(self, f.name) is None for f in fields(self))

    def runtime_parts(self) -> dict[str, object]:
        """The :class:`RuntimeParts` fields to swap (every part set but the limits)."""
        return {f.name: getattr(self, f.name) for f in fields(self)
                if f.name not in _NOT_PARTS and getattr(self, f.name) is not None}

    def over(self, base: Changes) -> Changes:
        """``base`` with every part this one sets replaced."""
        return replace(base, **{f.name: getattr(self, f.name) for f in fields(self)
                                if getattr(self, f.name) is not None})


_NOT_PARTS = ("limits", "phases")
#: [byte] Room for one approval in ``approvals.json`` (an approval with the longest note
#: takes about half of it).
APPROVAL_BYTES = 1024


@dataclass
class RecentTelemetry:
    """The last few telemetry records and the observations they gave, for dry runs.

    Args:
        size: How many of each are kept (``limits.dry_run_records``).
    """

    size: int
    records: deque[dict[str, object]] = field(init=False)
    observations: deque[np.ndarray] = field(init=False)

    def __post_init__(self) -> None:
        self.records = deque(maxlen=self.size)
        self.observations = deque(maxlen=self.size)

    def add_record(self, record: Mapping[str, object]) -> None:
        self.records.append(dict(record))

    def add_observation(self, observation: Mapping[str, float]) -> None:
        """A decision record's named observation (in the spec's order)."""
        self.observations.append(np.array(list(observation.values()), dtype=float))


def build_changes(kind: str, files: Mapping[str, bytes], bundle: Bundle,
                  limits: UpdateLimits | None = None) -> Changes:
    """Parse an update's files into the changes it makes (structural checks).

    A policy's ``policy.npz`` is checked for structure, decompressed size and array shapes
    against the bundle's observation and action specs before any array is decompressed
    (:func:`flight_bundle.npz.read_arrays`). The ground runs this same function before it
    signs (:func:`pipeline.signing.make_update`).

    Args:
        kind: The update's kind.
        files: Its files by name.
        bundle: The flying bundle (its specs).
        limits: The limits in force (default :class:`UpdateLimits`).

    Raises:
        UpdateError: invalid schema, an archive refused, shapes that do not fit the specs,
            non-finite weights; the message names the file (and the archive's entry).
    """
    limits = limits or UpdateLimits()
    try:
        if kind == "policy":
            meta = PolicyMeta.model_validate_json(files["policy.json"])
            if tuple(meta.observation_names) != bundle.observation_spec.names:
                raise UpdateError(
                    f"policy.json: observation_names: expected the bundle's "
                    f"{list(bundle.observation_spec.names)}, got {list(meta.observation_names)}"
                )
            if tuple(meta.action_names) != bundle.action_spec.names:
                raise UpdateError(
                    f"policy.json: action_names: expected the bundle's "
                    f"{list(bundle.action_spec.names)}, got {list(meta.action_names)}"
                )
            arrays = read_arrays(files["policy.npz"], "policy.npz",
                                 max_entries=limits.max_archive_entries,
                                 max_bytes=limits.max_archive_bytes,
                                 expect=lambda shapes: check_shapes(meta, shapes))
            return Changes(policy=NumpyPolicy(meta, arrays))
        if kind == "translator":
            config = TranslatorConfig.model_validate_json(files["translator.json"])
            return Changes(translator=Translator(config, bundle.observation_spec))
        if kind == "config":
            return _config_changes(
                RuntimeConfigUpdate.model_validate_json(files["runtime_config.json"]), bundle
            )
        if kind == "hook":
            compile(files["hook.py"], "hook.py", "exec")
            return Changes()
    except UpdateError:
        raise
    except (ValidationError, ValueError, OSError, SyntaxError, KeyError) as exc:
        raise UpdateError(f"{kind} update: invalid content: {str(exc)[:400]}") from exc
    except PipelineError as exc:
        raise UpdateError(f"{kind} update: {exc}") from exc
    raise UpdateError(f"update kind {kind!r} is not known to this runtime")


def _config_changes(cfg: RuntimeConfigUpdate, bundle: Bundle) -> Changes:
    known = list(bundle.action_spec.names)
    for where, names in (("authority.actions", cfg.authority.actions if cfg.authority else {}),
                         ("phases", cfg.phases or {})):
        unknown = sorted(set(names) - set(known))
        if unknown:
            raise UpdateError(
                f"runtime_config.json: {where}: unknown actions {unknown}; known: {known}"
            )
    if all(getattr(cfg, f) is None for f in type(cfg).model_fields):
        raise UpdateError("runtime_config.json: changes nothing (all keys absent)")
    return Changes(authority=cfg.authority, downlink=cfg.downlink, limits=cfg.updates,
                   approvals=cfg.approvals, phases=cfg.phases)


def parse_approvals(data: bytes, settings: ApprovalSettings) -> tuple[Approval, ...]:
    """The approvals of an ``approval`` update's ``approvals.json``, at most
    ``settings.max_per_file`` of them.

    Raises:
        UpdateError: not an approval file, or too many approvals (the file is refused whole:
            none of them is applied).
    """
    try:
        approvals = ApprovalFile.model_validate_json(data).approvals
    except (ValidationError, ValueError) as exc:
        raise UpdateError(f"approvals.json: invalid content: {str(exc)[:400]}") from exc
    if len(approvals) > settings.max_per_file:
        raise UpdateError(f"approvals.json: too_many: {len(approvals)} approvals, more than "
                          f"max_per_file {settings.max_per_file}; none applied (hint: split "
                          "them over several files)")
    return approvals


def dry_run(kind: str, changes: Changes, parts: RuntimeParts, recent: RecentTelemetry,
            samples: int, rng: np.random.Generator) -> None:
    """Run the new part on recent telemetry and sampled inputs before it is trusted.

    Args:
        kind: The update's kind.
        changes: What :func:`build_changes` made of it.
        parts: What the runtime runs now (the parts the new one must work with).
        recent: Recent telemetry and observations.
        samples: How many observations to sample in [-1, 1] besides the recent ones.
        rng: Where the samples come from.

    Raises:
        UpdateError: outputs not finite, probabilities not summing to one, or a translator
            that refuses every recent record.
    """
    if kind == "translator" and changes.translator is not None:
        obs = _translate_recent(changes.translator, list(recent.records), parts)
        check_policy(parts.policy, obs, "current policy on the new translator", samples, rng)
    elif kind == "policy" and changes.policy is not None:
        check_policy(changes.policy, list(recent.observations), "new policy", samples, rng)
    elif kind == "config" and changes.authority is not None:
        for action in parts.policy.action_names:
            changes.authority.of(action)


def _translate_recent(translator: Translator, records: list[dict[str, object]],
                      parts: RuntimeParts) -> list[np.ndarray]:
    """The observations a new translator gives for the recent records it accepts."""
    size = parts.observation_spec.size
    obs, problems = [], []
    for record in records:
        try:
            t = translator.translate(record)
        except TelemetryError as exc:
            problems.append(str(exc))
            continue
        if t.observation.shape != (size,) or not np.all(np.isfinite(t.observation)):
            raise UpdateError(f"dry run: translator gave observation "
                              f"{t.observation.tolist()} (expected {size} finite values)")
        obs.append(t.observation)
    if records and not obs:
        raise UpdateError(f"dry run: the new translator refuses all {len(records)} "
                          f"recent telemetry records, e.g. {problems[0][:300]}")
    return obs


def check_policy(policy: NumpyPolicy, recent: Sequence[np.ndarray], what: str, samples: int,
                 rng: np.random.Generator) -> None:
    """Finite probabilities that sum to one on ``recent`` plus ``samples`` sampled inputs.

    Raises:
        UpdateError: the first problem found, naming ``what``.
    """
    n = policy.observation_size
    sampled = rng.uniform(-1.0, 1.0, size=(samples, n))
    batch = np.vstack([np.asarray(recent, dtype=float).reshape(-1, n), sampled])
    with np.errstate(all="ignore"):
        probs = policy.probs(batch)
    shape = (len(batch), len(policy.action_names))
    if probs.shape != shape:
        raise UpdateError(f"dry run: {what}: probabilities of shape {probs.shape}, "
                          f"expected {shape}")
    bad = ~np.all(np.isfinite(probs), axis=1)
    if bad.any():
        first = int(np.argmax(bad))
        src = "recent telemetry" if first < len(recent) else "sampled input"
        raise UpdateError(
            f"dry run: {what} gives non-finite action probabilities on {int(bad.sum())} of "
            f"{len(batch)} observations ({len(recent)} from recent telemetry), first on "
            f"{src} #{first}; refused"
        )
    sums = probs.sum(axis=1)
    if np.any(np.abs(sums - 1.0) > PROBABILITY_SUM_TOLERANCE) or np.any(probs < 0):
        raise UpdateError(f"dry run: {what}: probabilities do not sum to 1 "
                          f"(worst {float(sums[np.argmax(np.abs(sums - 1))]):.6g})")
