"""``load_mission``: the one way every stage, test and tool reads a mission file.

compose (Hydra: defaults list + overrides) -> resolve -> plain containers -> ``model_validate``.
No ``DictConfig`` leaves this module. Every problem is reported at once as a
:class:`~schemas.errors.ConfigError` naming the file, the field path, what was expected and what
came, with a did-you-mean for unknown keys.
"""

from __future__ import annotations

import difflib
import typing
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ValidationError

from schemas.errors import ConfigError, Problem
from schemas.mission import MissionConfig


class _UniqueKeyLoader(yaml.SafeLoader):
    """A YAML loader that refuses duplicate keys (PyYAML keeps the last one silently)."""


def _construct_mapping(loader: _UniqueKeyLoader, node: yaml.MappingNode, deep: bool = False):
    seen: dict[Any, int] = {}
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=deep)
        if key in seen:
            raise yaml.constructor.ConstructorError(
                None,
                None,
                f"key {key!r} appears twice (first on line {seen[key] + 1}); "
                "a telemetry column or setting may be given once only",
                key_node.start_mark,
            )
        seen[key] = key_node.start_mark.line
    return loader.construct_mapping(node, deep=deep)


_UniqueKeyLoader.add_constructor(
    yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping
)


def _check_yaml(path: Path) -> None:
    """Parse the raw file first so malformed YAML gets a message with line and column."""
    where = str(path)
    try:
        data = yaml.load(path.read_text(encoding="utf-8"), Loader=_UniqueKeyLoader)  # noqa: S506
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark
        pos = f"line {mark.line + 1}, column {mark.column + 1}: " if mark else ""
        raise ConfigError(
            [Problem(where, "", f"malformed YAML: {pos}{exc.problem or exc}")]
        ) from exc
    except yaml.YAMLError as exc:
        raise ConfigError([Problem(where, "", f"malformed YAML: {exc}")]) from exc
    if not isinstance(data, dict):
        raise ConfigError(
            [Problem(where, "", f"expected a mapping of settings, got {type(data).__name__}")]
        )


def _model_at(path: Sequence[str | int]) -> type[BaseModel] | None:
    """The pydantic model that holds the field at ``path`` (for did-you-mean)."""
    model: Any = MissionConfig
    for part in path:
        if isinstance(part, int) or (isinstance(part, str) and part.isdigit()):
            continue
        if not (isinstance(model, type) and issubclass(model, BaseModel)):
            return None
        fields = {f.alias or n: f for n, f in model.model_fields.items()}
        if part not in fields:
            return None
        model = _unwrap(fields[part].annotation)
        if model is None:
            return None
    return model if isinstance(model, type) and issubclass(model, BaseModel) else None


def _unwrap(annotation: Any) -> Any:
    """Find the model inside Optional[...], tuple[Model, ...], dict[str, Model]."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    for arg in typing.get_args(annotation):
        found = _unwrap(arg)
        if found is not None:
            return found
    return None


def _field_names(model: type[BaseModel]) -> list[str]:
    return [f.alias or n for n, f in model.model_fields.items()]


def _dotted(loc: Iterable[str | int]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def _show(value: Any) -> str:
    if isinstance(value, str):
        return f'"{value}"'
    text = repr(value)
    return text if len(text) < 80 else text[:77] + "..."


def format_validation_error(exc: ValidationError, where: str) -> list[Problem]:
    """Turn pydantic's errors into one :class:`Problem` each, in the house message form."""
    problems: list[Problem] = []
    errors = exc.errors(include_url=False)
    suggested = set()  # "missing" errors explained by a misspelt key are not repeated
    for err in errors:
        if err["type"] == "extra_forbidden":
            model = _model_at(err["loc"][:-1])
            close = difflib.get_close_matches(
                str(err["loc"][-1]), _field_names(model) if model else [], n=1, cutoff=0.6
            )
            if close:
                suggested.add((*err["loc"][:-1], close[0]))
    for err in errors:
        if err["type"] == "missing" and tuple(err["loc"]) in suggested:
            continue
        loc = [p for p in err["loc"] if not (isinstance(p, str) and p.startswith("function-"))]
        kind = err["type"]
        ctx = err.get("ctx") or {}
        if kind == "mission" and "problems" in ctx:
            for path, message in ctx["problems"]:
                problems.append(Problem(where, _dotted([*loc, *path.split(".")]), message))
            continue
        field = _dotted(loc)
        if kind == "extra_forbidden":
            model = _model_at(loc[:-1])
            known = _field_names(model) if model else []
            close = difflib.get_close_matches(str(loc[-1]), known, n=1, cutoff=0.6)
            hint = f"; did you mean {close[0]!r}?" if close else ""
            listing = f" Known keys here: {', '.join(known)}." if known else ""
            message = f"unknown key {str(loc[-1])!r}{hint}{listing}"
        elif kind == "missing":
            message = "required setting is missing"
        elif kind in ("quantity", "feature", "telemetry_unit"):
            message = err["msg"]
        elif kind == "value_error":
            message = err["msg"].removeprefix("Value error, ")
            if "input" in err and not isinstance(err["input"], dict | list):
                message += f" (got {_show(err['input'])})"
        else:
            message = f"{err['msg'][0].lower()}{err['msg'][1:]}, got {_show(err.get('input'))}"
        problems.append(Problem(where, field, message))
    return problems


def lookup(data: Any, key: str) -> tuple[bool, Any]:
    """``(found, value)`` at a dotted key of composed mission data (list items by index)."""
    node = data
    for part in key.split("."):
        if isinstance(node, dict) and part in node:
            node = node[part]
        elif isinstance(node, list) and part.isdigit() and int(part) < len(node):
            node = node[int(part)]
        else:
            return False, None
    return True, node


def _known_path(data: Any, key: str) -> bool:
    return lookup(data, key)[0]


def _valid_model_path(key: str) -> tuple[bool, str]:
    """Whether a dotted override key names a mission field; if not, a did-you-mean hint."""
    parts = key.split(".")
    model: Any = MissionConfig
    mapping_key = False  # the next part is a key of a dict of models (a name the file chooses)
    for i, part in enumerate(parts):
        if part.isdigit() or mapping_key:
            mapping_key = False
            continue
        if not (isinstance(model, type) and issubclass(model, BaseModel)):
            return True, ""  # inside a dict or list of plain values: let validation judge
        fields = {f.alias or n: f for n, f in model.model_fields.items()}
        if part not in fields:
            close = difflib.get_close_matches(part, list(fields), n=1, cutoff=0.6)
            prefix = ".".join(parts[:i])
            hint = f"; did you mean {'.'.join([*parts[:i], close[0]])!r}?" if close else ""
            where = f" under {prefix!r}" if prefix else ""
            return False, f"unknown key {part!r}{where}{hint}"
        annotation = fields[part].annotation
        mapping_key = typing.get_origin(annotation) is dict or any(
            typing.get_origin(arg) is dict for arg in typing.get_args(annotation)
        )
        model = _unwrap(annotation) or typing.Any
    return True, ""


def compose(path: str | Path, overrides: Sequence[str] = ()) -> dict[str, Any]:
    """Compose a mission file with Hydra (defaults list, overrides) into plain containers.

    Raises:
        ConfigError: missing file, malformed YAML, or a bad override.
    """
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from omegaconf import OmegaConf

    path = Path(path)
    where = str(path)
    if not path.is_file():
        siblings = sorted(p.name for p in path.parent.glob("*.yaml")) if path.parent.is_dir() else []
        hint = f" (found here: {', '.join(siblings)})" if siblings else ""
        raise ConfigError([Problem(where, "", f"mission file not found{hint}")])
    _check_yaml(path)

    def run(ovr: Sequence[str]) -> dict[str, Any]:
        GlobalHydra.instance().clear()
        with initialize_config_dir(config_dir=str(path.parent.resolve()), version_base=None):
            cfg = hydra_compose(config_name=path.stem, overrides=list(ovr))
        return OmegaConf.to_container(cfg, resolve=True)  # type: ignore[return-value]

    try:
        base = run(())
        parsed = OverridesParser.create().parse_overrides(list(overrides))
    except ConfigError:
        raise
    except Exception as exc:
        raise ConfigError([Problem(where, "", f"cannot compose: {exc}")]) from exc
    problems: list[Problem] = []
    fixed: list[str] = []
    for text, override in zip(overrides, parsed, strict=True):
        key = override.key_or_group
        ok, hint = _valid_model_path(key)
        if not ok:
            problems.append(Problem("override", key, hint))
        elif override.is_add() or override.is_delete() or _known_path(base, key):
            fixed.append(text)
        else:
            fixed.append("+" + text)  # a field left at its default in the file
    if problems:
        raise ConfigError(problems)
    try:
        return run(fixed) if fixed else base
    except Exception as exc:
        raise ConfigError([Problem("override", "", f"cannot apply overrides: {exc}")]) from exc


def load_mission(path: str | Path, overrides: Sequence[str] = ()) -> MissionConfig:
    """Read, compose and validate a mission file.

    Args:
        path: The mission YAML (e.g. ``missions/lime.yaml``).
        overrides: Hydra overrides such as ``battery.capacity="10 W*h"``.

    Raises:
        ConfigError: every problem found, each naming file, field, expectation and finding.
    """
    data = compose(path, overrides)
    try:
        return MissionConfig.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(format_validation_error(exc, str(path))) from exc
