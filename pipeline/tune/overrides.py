"""Mission override files: flat dotted keys, written from the best trial, read back as Hydra
overrides by ``pipeline check`` / ``pipeline run --override FILE``."""

from __future__ import annotations

import copy
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml

from pipeline.rundir import write_text_atomic
from pipeline.tune.space import current_value
from schemas.errors import ConfigError, Problem
from schemas.loader import lookup
from schemas.mission import MissionConfig


def hydra_literal(value: Any) -> str:
    """A value as Hydra's override grammar reads it back unchanged."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(value, list | tuple):
        return "[" + ", ".join(hydra_literal(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k}: {hydra_literal(v)}" for k, v in value.items()) + "}"
    raise ConfigError([Problem("override", "", f"cannot write a {type(value).__name__} value")])


def _unset_dropped(value: Any) -> Any:
    """A copy without the keys left unset (None), as a person would write the section."""
    if isinstance(value, dict):
        return {k: _unset_dropped(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [_unset_dropped(v) for v in value]
    return value


def override_entries(
    composed: dict[str, Any], mission: MissionConfig, values: dict[str, Any]
) -> dict[str, Any]:
    """Dotted key -> value entries that set ``values`` on top of the composed mission file.

    A key inside a list the file does not write (``reward.terms`` left at the schema's
    default) becomes the whole list, taken from the resolved mission with the value set.
    """
    entries: dict[str, Any] = {}
    for key, value in values.items():
        parts = key.split(".")
        for i in range(1, len(parts)):
            if parts[i].isdigit() and not lookup(composed, ".".join(parts[:i]))[0]:
                head = ".".join(parts[:i])
                whole = entries.get(head)
                if whole is None:
                    whole = _unset_dropped(current_value(mission, head))
                node = whole
                for part in parts[i:-1]:
                    node = node[int(part)] if isinstance(node, list) else node[part]
                last = parts[-1]
                node[int(last) if isinstance(node, list) else last] = value
                entries[head] = whole
                break
        else:
            entries[key] = value
    return entries


def apply_entries(composed: dict[str, Any], entries: dict[str, Any]) -> dict[str, Any]:
    """A copy of the composed mission with the entries set, as Hydra would set them from
    :func:`as_overrides` (missing mappings are created; list items must exist)."""
    data = copy.deepcopy(composed)
    for key, value in entries.items():
        node: Any = data
        parts = key.split(".")
        for part in parts[:-1]:
            node = node[int(part)] if isinstance(node, list) else node.setdefault(part, {})
        last = parts[-1]
        if isinstance(node, list):
            node[int(last)] = copy.deepcopy(value)
        else:
            node[last] = copy.deepcopy(value)
    return data


def as_overrides(entries: dict[str, Any]) -> list[str]:
    """Entries as Hydra override strings (``key=value``)."""
    return [f"{k}={hydra_literal(v)}" for k, v in entries.items()]


def override_key(text: str) -> str:
    """The dotted key of a Hydra override (``+a.b=1`` -> ``a.b``)."""
    return text.split("=", 1)[0].lstrip("+~")


def merged(overrides: Sequence[str]) -> list[str]:
    """Overrides with each key once, the last one given winning (Hydra refuses repeats)."""
    last = {override_key(o): o for o in overrides}
    return list(last.values())


def override_args(path: str | Path) -> list[str]:
    """The Hydra overrides an override file holds (``--override FILE``).

    Raises:
        ConfigError: a missing or malformed file, or one that is not a mapping of dotted keys.
    """
    path = Path(path)
    where = str(path)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ConfigError([Problem(where, "", f"cannot read the override file: {exc}")]) from exc
    except yaml.YAMLError as exc:
        raise ConfigError([Problem(where, "", f"malformed YAML: {exc}")]) from exc
    if data is None:
        return []
    if not isinstance(data, dict) or not all(isinstance(k, str) for k in data):
        raise ConfigError([Problem(where, "", "expected a mapping of dotted keys to values "
                                   "(train.learning_rate: 0.0003)")])
    return as_overrides(data)


def write_override_file(path: Path, entries: dict[str, Any], header: Sequence[str],
                        was: dict[str, Any]) -> None:
    """Write the override file: the header as comments, one line per key, the old value after."""
    lines = [f"# {h}" for h in header]
    for key, value in entries.items():
        text = yaml.safe_dump({key: value}, default_flow_style=True, width=10_000,
                              sort_keys=False).strip().removeprefix("{").removesuffix("}")
        old = was.get(key)
        note = "" if old is None else f"  # mission: {old if isinstance(old, str) else json.dumps(old)}"
        lines.append(text + note)
    write_text_atomic(path, "\n".join(lines) + "\n")
