"""Sweep expansion: mission files and overrides into :class:`~pipeline.sweep.trial.Trial` s.

The three sources of sweep axes (comma lists on the command line, lists in the file where the
schema expects one value, several mission files) and the seed split are described in
:mod:`pipeline.sweep`.
"""

from __future__ import annotations

import copy
import itertools
import types
import typing
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ValidationError

from pipeline.rundir import stage_key
from pipeline.sweep.trial import Trial
from schemas.errors import ConfigError, Problem
from schemas.mission import MissionConfig


def _is_scalar(annotation: Any) -> bool:
    """Whether a field holds one value (number, string, flag, choice), possibly optional."""
    if annotation in (int, float, str, bool):
        return True
    origin = typing.get_origin(annotation)
    if origin is typing.Literal:
        return True
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        return bool(args) and all(_is_scalar(a) for a in args)
    return False


def _model_of(annotation: Any) -> type[BaseModel] | None:
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        found = [m for a in typing.get_args(annotation) if (m := _model_of(a)) is not None]
        return found[0] if len(found) == 1 else None
    return None


def _container_of(annotation: Any) -> tuple[str, type[BaseModel]] | None:
    """``("list", Model)`` for tuple[Model, ...], ``("dict", Model)`` for dict[str, Model]."""
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if origin in (tuple, list) and args and (model := _model_of(args[0])) is not None:
        return "list", model
    if origin is dict and len(args) == 2 and (model := _model_of(args[1])) is not None:
        return "dict", model
    return None


def file_axes(data: Any, model: type[BaseModel] = MissionConfig, prefix: str = "") -> list[
    tuple[str, list[Any]]
]:
    """Lists in composed mission data where the schema expects one value.

    Args:
        data: The composed mission (plain containers).
        model: The model ``data`` is validated against.
        prefix: Dotted path of ``data`` (for nested calls).

    Returns:
        ``(dotted key, values)`` per sweep axis, in field order.
    """
    axes: list[tuple[str, list[Any]]] = []
    if not isinstance(data, dict):
        return axes
    for name, info in model.model_fields.items():
        key = info.alias or name
        if key not in data:
            continue
        value = data[key]
        path = f"{prefix}{key}"
        annotation = info.annotation
        if _is_scalar(annotation):
            if isinstance(value, list):
                if not value:
                    raise ConfigError(
                        [Problem("sweep", path, "expected one value or a list of values to "
                                 "sweep, got an empty list")]
                    )
                axes.append((path, list(value)))
            continue
        if (sub := _model_of(annotation)) is not None:
            axes.extend(file_axes(value, sub, f"{path}."))
        elif (container := _container_of(annotation)) is not None:
            kind, sub = container
            if kind == "list" and isinstance(value, list):
                for i, item in enumerate(value):
                    axes.extend(file_axes(item, sub, f"{path}.{i}."))
            elif kind == "dict" and isinstance(value, dict):
                for k, item in value.items():
                    axes.extend(file_axes(item, sub, f"{path}.{k}."))
    return axes


def _set(data: dict[str, Any], dotted: str, value: Any) -> None:
    node: Any = data
    parts = dotted.split(".")
    for part in parts[:-1]:
        node = node[int(part)] if isinstance(node, list) else node[part]
    last = parts[-1]
    if isinstance(node, list):
        node[int(last)] = value
    else:
        node[last] = value


def _get(data: Any, dotted: str) -> Any:
    node = data
    for part in dotted.split("."):
        node = node[int(part)] if isinstance(node, list) else node.get(part)
    return node


def split_overrides(overrides: Sequence[str]) -> tuple[list[str], list[tuple[str, list[str]]]]:
    """Separate plain overrides from sweeps (``key=a,b``, ``key=range(0,3)``).

    Returns:
        ``(plain overrides, [(key, ["key=a", "key=b"]), ...])``.

    Raises:
        ConfigError: an override Hydra cannot parse.
    """
    from hydra.core.override_parser.overrides_parser import OverridesParser

    try:
        parsed = OverridesParser.create().parse_overrides(list(overrides))
    except Exception as exc:
        raise ConfigError([Problem("override", "", f"cannot parse: {exc}")]) from exc
    plain: list[str] = []
    sweeps: list[tuple[str, list[str]]] = []
    for text, override in zip(overrides, parsed, strict=True):
        if override.is_sweep_override():
            key = override.get_key_element()
            values = [f"{key}={v}" for v in override.sweep_string_iterator()]
            if not values:
                raise ConfigError([Problem("override", key, f"the sweep {text!r} is empty")])
            sweeps.append((key, values))
        else:
            plain.append(text)
    return plain, sweeps


def _validate(where: str, data: dict[str, Any]) -> MissionConfig:
    from schemas.loader import format_validation_error

    try:
        return MissionConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc, where)) from exc


def _trial_id(index: int, mission: MissionConfig) -> str:
    return f"{index:03d}-{mission.name}-{stage_key('trial', 1, mission, {})[:8]}"


def expand(
    missions: Sequence[str | Path], overrides: Sequence[str] = (), *, split_seeds: bool = True
) -> list[Trial]:
    """Every trial of a sweep over mission files, command-line sweeps and in-file lists.

    Args:
        missions: Mission files (one or more).
        overrides: Hydra overrides; comma lists and other Hydra sweeps become sweep axes.
        split_seeds: Make each training seed its own trial.

    Returns:
        The trials, in order: mission file, then command-line axes, then in-file axes, then seed.

    Raises:
        ConfigError: a bad file or override, or a trial whose values do not validate (all
            problems of all trials are reported at once, each naming its trial's settings).
    """
    from schemas.loader import compose

    plain, sweeps = split_overrides(overrides)
    trials: list[Trial] = []
    problems: list[Problem] = []
    for path in missions:
        where = str(path)
        for combo in itertools.product(*(values for _, values in sweeps)):
            composed = compose(path, [*plain, *combo])
            cli = {key: _get(composed, key) for key, _ in sweeps}
            axes = file_axes(composed)
            for point in itertools.product(*(values for _, values in axes)):
                data = copy.deepcopy(composed)
                settings: dict[str, Any] = {}
                if len(missions) > 1:
                    settings["mission"] = where
                settings.update(cli)
                for (key, _), value in zip(axes, point, strict=True):
                    _set(data, key, value)
                    settings[key] = value
                seeds = _get(data, "train.seeds") if split_seeds else None
                seed_list = seeds if isinstance(seeds, list) and len(seeds) > 1 else [None]
                for seed in seed_list:
                    one = copy.deepcopy(data)
                    row = dict(settings)
                    if seed is not None:
                        _set(one, "train.seeds", [seed])
                        row["train.seeds"] = seed
                    label = ", ".join(f"{k}={v}" for k, v in row.items()) or "base"
                    try:
                        mission = _validate(f"{where} ({label})", one)
                    except ConfigError as exc:
                        problems.extend(exc.problems)
                        continue
                    trials.append(
                        Trial(
                            trial_id=_trial_id(len(trials), mission),
                            source=where,
                            settings=row,
                            mission=mission,
                            composed=one,
                        )
                    )
    if problems:
        raise ConfigError(problems)
    return trials


def sweep_hash(trials: Sequence[Trial]) -> str:
    """A short hash of every trial's resolved mission (names the default sweep dir)."""
    return stage_key("sweep", 1, [t.mission for t in trials], {})[:12]
