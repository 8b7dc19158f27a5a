"""Render a resolved mission as a rich table, every value with its SI unit."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from pydantic import BaseModel
from rich.table import Table

from schemas.quantity import QuantityInfo, format_si

if TYPE_CHECKING:
    from schemas.mission import MissionConfig


def _info(model: BaseModel, name: str) -> QuantityInfo | None:
    field = type(model).model_fields[name]
    for meta in field.metadata:
        if isinstance(meta, QuantityInfo):
            return meta
    for arg in getattr(field.annotation, "__args__", ()) or ():
        for meta in getattr(arg, "__metadata__", ()):
            if isinstance(meta, QuantityInfo):
                return meta
    return None


def _rows(value: Any, path: str, info: QuantityInfo | None = None):
    if isinstance(value, BaseModel):
        for name in type(value).model_fields:
            if not path and name == "uncertainty":
                continue  # its own lines (schemas.uncertainty.describe)
            field = type(value).model_fields[name]
            key = field.alias or name
            yield from _rows(getattr(value, name), f"{path}.{key}" if path else key, _info(value, name))
    elif isinstance(value, dict):
        for key, item in value.items():
            yield from _rows(item, f"{path}.{key}")
    elif isinstance(value, tuple | list) and value and isinstance(value[0], BaseModel):
        for i, item in enumerate(value):
            yield from _rows(item, f"{path}[{i}]")
    elif info is not None and value is not None:
        if isinstance(value, tuple) and not info.vector:
            yield path, "[" + ", ".join(format_si(v, info) for v in value) + "]"
        else:
            yield path, format_si(value, info)
    else:
        yield path, str(value) if not isinstance(value, tuple) else str(list(value))


def mission_table(config: BaseModel, source: str = "") -> Table:
    """A two-column table (setting, value with unit) of the whole resolved mission."""
    table = Table(title=f"mission {getattr(config, 'name', '')} ({source})", show_lines=False)
    table.add_column("setting", style="cyan", no_wrap=True)
    table.add_column("value (SI)", overflow="fold")
    for path, text in _rows(config, ""):
        table.add_row(path, text)
    for path, text in _derived(config):
        table.add_row(path, text, style="dim")
    return table


def _derived(config: MissionConfig):
    """Values computed from the file, shown so a reader sees what the twin will use."""
    import math

    orbit = config.orbit
    el = orbit.keplerian
    yield "(derived) orbit.epoch_utc", orbit.epoch_utc.isoformat()
    yield (
        "(derived) orbit.keplerian",
        f"a={el['a']:.1f} m, e={el['e']:.5f}, i={math.degrees(el['i']):.3f} deg, "
        f"raan={math.degrees(el['raan']):.3f} deg, argp={math.degrees(el['argp']):.3f} deg, "
        f"nu={math.degrees(el['nu']):.3f} deg",
    )
    yield "(derived) orbit.period", f"{orbit.period_s:.1f} s"
    inertia = ", ".join(f"{x:.5g}" for x in config.spacecraft.inertia_B.diagonal())
    yield "(derived) spacecraft.inertia_B", f"diag[{inertia}] kg*m**2"
    spec = config.observation_spec
    yield "(derived) observation", f"{spec.size} components: {', '.join(spec.names)}"
    yield "(derived) actions", ", ".join(config.action_spec.names)
