"""Quantities with units at the boundary, SI floats inside.

A mission file writes every dimensioned value with its unit (``"4 kg"``, ``"20 W*h"``,
``"6000 rpm"``). The pydantic types here parse those strings with unyt, check the dimension,
and hold the value as a float in SI units. A bare number where a unit is needed is an error.
"""

from __future__ import annotations

import functools
import itertools
import re
from dataclasses import dataclass
from typing import TYPE_CHECKING, Annotated, Any

import numpy as np
from pydantic import BeforeValidator
from pydantic_core import PydanticCustomError

from schemas.errors import UnitError

if TYPE_CHECKING:  # unyt is imported on first use, not with the schemas
    from unyt import Unit, UnitRegistry


def _show(value: Any) -> str:
    """Quote strings the way a user wrote them in YAML."""
    return f'"{value}"' if isinstance(value, str) else repr(value)


@dataclass(frozen=True)
class Dimension:
    """A physical dimension as the mission file knows it.

    Attributes:
        name: Key used in code and in telemetry maps (``"energy"``).
        article: ``"a"`` or ``"an"``, for messages.
        si: The SI unit values are stored in (``"J"``).
        example: What a user would write (``"20 W*h"``).
    """

    name: str
    article: str
    si: str
    example: str

    @property
    def label(self) -> str:
        return f"{self.article} {self.name.replace('_', ' ')}"


DIMENSIONS: dict[str, Dimension] = {
    d.name: d
    for d in [
        Dimension("mass", "a", "kg", "4 kg"),
        Dimension("length", "a", "m", "550 km"),
        Dimension("area", "an", "m**2", "0.06 m**2"),
        Dimension("volume", "a", "m**3", "0.0034 m**3"),
        Dimension("time", "a", "s", "60 s"),
        Dimension("energy", "an", "J", "20 W*h"),
        Dimension("power", "a", "W", "5 W"),
        Dimension("angle", "an", "rad", "51.6 deg"),
        Dimension("angular_velocity", "an", "rad/s", "6000 rpm"),
        Dimension("velocity", "a", "m/s", "7.6 km/s"),
        Dimension("force", "a", "N", "10 mN"),
        Dimension("torque", "a", "N*m", "1 mN*m"),
        Dimension("inertia", "an", "kg*m**2", "1.6e-5 kg*m**2"),
        Dimension("angular_momentum", "an", "N*m*s", "10 mN*m*s"),
        Dimension("dipole", "a", "A*m**2", "0.2 A*m**2"),
        Dimension("voltage", "a", "V", "7.4 V"),
        Dimension("current", "a", "A", "500 mA"),
        Dimension("charge", "a", "C", "2.6 A*h"),
        Dimension("resistance", "a", "ohm", "0.1 ohm"),
        Dimension("magnetic_field", "a", "T", "30000 nT"),
        Dimension("temperature", "a", "K", "20 degC"),
        Dimension("rate", "a", "1/s", "0.003 1/s"),
        Dimension("dimensionless", "a", "dimensionless", "0.5"),
    ]
}


@functools.cache
def _registry() -> UnitRegistry:
    from unyt import UnitRegistry, dimensions

    registry = UnitRegistry()
    # Engineers write "W*h" and "A*h"; unyt calls the hour "hr". Teach it "h".
    registry.add("h", 3600.0, dimensions.time, tex_repr=r"\rm{h}")
    return registry


@functools.cache
def _unit(text: str) -> Unit:
    from unyt import Unit

    return Unit(text, registry=_registry())


_NUMBER_UNIT = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(.*?)\s*$")


def unit_factor(unit: str, dimension: str) -> float:
    """Return the factor that converts a value in ``unit`` to SI for ``dimension``.

    An affine unit (``degC``, ``degF``) has an offset too: see :func:`unit_affine`; this
    factor alone converts differences in it.

    Raises:
        UnitError: the unit is unknown or has another dimension.
    """
    return unit_affine(unit, dimension)[0]


def unit_affine(unit: str, dimension: str) -> tuple[float, float]:
    """``(factor, offset)`` with ``SI = value * factor + offset`` for a value in ``unit``
    (offset 0 but for affine units: ``degC`` -> ``(1.0, 273.15)``), evaluated with unyt.

    Raises:
        UnitError: the unit is unknown or has another dimension.
    """
    return _affine(unit or "", dimension)


@functools.cache
def _affine(unit: str, dimension: str) -> tuple[float, float]:
    dim = DIMENSIONS[dimension]
    target = _unit(dim.si)
    try:
        source = _unit(unit or "dimensionless")
    except Exception as exc:
        raise UnitError(f"unknown unit {_show(unit)}; expected {dim.label} like \"{dim.example}\"") from exc
    if source.dimensions != target.dimensions:
        raise UnitError(
            f"unit {_show(unit)} is not {dim.label}; expected a unit like {_show(dim.example.split(' ', 1)[-1])}"
        )
    from unyt import unyt_array

    factor = float(source.get_conversion_factor(target)[0])
    offset = float(unyt_array(0.0, source).to_value(target))  # nonzero for degC, degF only
    return factor, offset


_UNIT_TOKEN = re.compile(r"(\*\*-?\d+|[*/()]|\s+|\d+)")
#: Most spellings shipped per column (the product of each symbol's spellings is capped).
MAX_SPELLINGS = 256
DIMENSIONLESS_SPELLINGS = ("dimensionless", "1")


def _same_unit(a: Unit, b: Unit) -> bool:
    return a.dimensions == b.dimensions and bool(
        np.isclose(float(a.get_conversion_factor(b)[0]), 1.0, rtol=1e-12, atol=0.0)
    )


def _symbol_spellings(symbol: str) -> list[str]:
    """Spellings of one unit symbol (``mA``): its names (``milliampere``, ``milliamp``) and
    their case variants, each only if unyt reads it as the same unit or, not reading it, no
    other case variant of it is a different unit (``RPM`` is ``rpm``; ``ma`` is refused,
    as ``MA`` is megaampere)."""
    from unyt._unit_lookup_table import default_unit_name_alternatives, unit_prefixes

    base = _unit(symbol)
    names = {symbol}
    for prefix, (_, prefix_name) in [("", (1.0, ""))] + list(unit_prefixes.items()):
        if not symbol.startswith(prefix):
            continue
        rest = symbol[len(prefix):]
        for key, alternatives in default_unit_name_alternatives.items():
            if rest == key or rest in alternatives:
                names |= {prefix_name + n for n in (key, *alternatives)}
    out = []
    for name in sorted(names):
        for variant in dict.fromkeys((name, name.lower(), name.upper(), name.title())):
            if _reads_as(variant, base):
                out.append(variant)
    return list(dict.fromkeys(out))


def _reads_as(spelling: str, base: Unit) -> bool:
    for variant in {spelling, spelling.lower(), spelling.upper(), spelling.title()}:
        try:
            unit = _unit(variant)
        except Exception:  # unyt raises several types for an unknown symbol
            continue
        if not _same_unit(unit, base):
            return False
    try:
        _unit(spelling)
    except Exception:  # unknown to unyt: a case variant whose every reading is ``base``
        return any(_safe_same(v, base) for v in {spelling.lower(), spelling.upper(), spelling.title()})
    return True


def _safe_same(spelling: str, base: Unit) -> bool:
    try:
        return _same_unit(_unit(spelling), base)
    except Exception:  # unknown to unyt
        return False


def unit_spellings(unit: str, dimension: str) -> dict[str, float]:
    """Other spellings of ``unit`` a telemetry header may give, each with its factor to
    ``unit`` (resolved with unyt on the ground, so the flight side only looks them up).

    ``"rpm"`` -> ``{"RPM": 1.0, ...}``; ``"mA"`` -> ``{"milliampere": 1.0, "milliamp": 1.0,
    ...}``; a dimensionless column also accepts ``"dimensionless"`` and ``"1"``. Every
    spelling is checked with unyt to convert to ``unit`` with the factor given.

    Raises:
        UnitError: ``unit`` is not a unit of ``dimension``.
    """
    return dict(_spellings(unit, dimension))


@functools.cache
def _spellings(unit: str, dimension: str) -> tuple[tuple[str, float], ...]:
    target = unit_factor(unit, dimension)
    if (unit or "").strip() in ("", "dimensionless"):
        return tuple((s, 1.0) for s in (*DIMENSIONLESS_SPELLINGS, "") if s != unit)
    parts = [p for p in _UNIT_TOKEN.split(unit) if p]
    choices = []
    for part in parts:
        if _UNIT_TOKEN.fullmatch(part):
            choices.append([part.strip()])
        else:
            choices.append(_symbol_spellings(part))
    out: dict[str, float] = {}
    for combo in itertools.islice(itertools.product(*choices), MAX_SPELLINGS):
        spelling = "".join(combo)
        if spelling == unit:
            continue
        canonical = "".join(c if len(ch) == 1 else p for c, ch, p in zip(combo, choices, parts, strict=True))
        try:
            factor = unit_factor(spelling, dimension) / target
        except UnitError:
            factor = unit_factor(canonical, dimension) / target  # a case variant unyt does not read
        out[spelling] = float(factor)
    return tuple(out.items())


def check_unit(unit: str, dimension: str) -> str:
    """Return ``unit`` unchanged if it measures ``dimension``, else raise :class:`UnitError`."""
    unit_factor(unit, dimension)
    return unit


def parse_quantity(value: Any, dimension: str) -> float:
    """Parse ``"20 W*h"`` into SI (``72000.0``) after checking its dimension.

    Raises:
        UnitError: with a message that says what was expected and what came.
    """
    dim = DIMENSIONS[dimension]
    expected = f"expected {dim.label} like \"{dim.example}\""
    if isinstance(value, bool) or value is None:
        raise UnitError(f"{expected}, got {_show(value)}")
    if isinstance(value, int | float | np.floating | np.integer):
        if dimension == "dimensionless":
            return float(value)
        raise UnitError(f"{expected}, got {_show(value)} (no unit)")
    if not isinstance(value, str):
        raise UnitError(f"{expected}, got {type(value).__name__} {_show(value)}")
    match = _NUMBER_UNIT.match(value)
    if match is None:
        raise UnitError(f"{expected}, got {_show(value)} (not a number followed by a unit)")
    number, unit = float(match.group(1)), match.group(2)
    if not unit and dimension != "dimensionless":
        raise UnitError(f"{expected}, got {_show(value)} (no unit)")
    try:
        factor, offset = unit_affine(unit, dimension)
    except UnitError as exc:
        raise UnitError(f"{expected}, got {_show(value)} ({exc})") from exc
    result = number * factor + offset
    if not np.isfinite(result):
        raise UnitError(f"{expected}, got {_show(value)} (not finite)")
    return result


def parse_difference(value: Any, dimension: str) -> float:
    """Parse a step or an interval (``"0.1 degC"`` -> 0.1 K): an affine unit's offset does not
    apply to a difference.

    Raises:
        UnitError: as :func:`parse_quantity`.
    """
    si = parse_quantity(value, dimension)  # checks it, and is the answer but for affine units
    if isinstance(value, str):
        match = _NUMBER_UNIT.match(value)
        if match is not None and match.group(2):
            return float(match.group(1)) * unit_affine(match.group(2), dimension)[0]
    return si


def parse_vector(value: Any, dimension: str, length: int = 3) -> tuple[float, ...]:
    """Parse a vector: ``["1 mN*m", "0 mN*m", ...]`` or ``"[1, 0, 2] mN*m"``.

    Raises:
        UnitError: a component is bad, or the length is wrong.
    """
    dim = DIMENSIONS[dimension]
    example = f'"[0, 0, 1] {dim.si}"' if dimension != "dimensionless" else "[0, 0, 1]"
    if isinstance(value, str) and value.strip().startswith("["):
        inner, _, unit = value.strip()[1:].partition("]")
        parts = [p for p in inner.replace(",", " ").split() if p]
        items: list[Any] = [f"{p} {unit.strip()}".strip() for p in parts]
        if dimension == "dimensionless" and not unit.strip():
            items = [float(p) if _NUMBER_UNIT.match(p) else p for p in parts]
    elif isinstance(value, list | tuple):
        items = list(value)
    else:
        raise UnitError(f"expected a {length}-vector of {dim.name} like {example}, got {_show(value)}")
    if len(items) != length:
        raise UnitError(
            f"expected a {length}-vector of {dim.name} like {example}, got {len(items)} components"
        )
    return tuple(parse_quantity(item, dimension) for item in items)


@dataclass(frozen=True)
class QuantityInfo:
    """Field metadata: which dimension a float field holds (in SI)."""

    dimension: str
    positive: bool = False
    vector: int = 0

    @property
    def si(self) -> str:
        return DIMENSIONS[self.dimension].si


def _validator(info: QuantityInfo):
    def validate(value: Any) -> Any:
        dim = DIMENSIONS[info.dimension]
        try:
            if info.vector:
                parsed: Any = parse_vector(value, info.dimension, info.vector)
            else:
                parsed = parse_quantity(value, info.dimension)
        except UnitError as exc:
            raise PydanticCustomError("quantity", str(exc)) from exc
        if info.positive and not info.vector and parsed <= 0:
            raise PydanticCustomError(
                "quantity",
                f"expected a positive {dim.name.replace('_', ' ')} like \"{dim.example}\", "
                f"got {_show(value)}",
            )
        return parsed

    return validate


@functools.cache
def Q(dimension: str, positive: bool = False, vector: int = 0) -> Any:
    """An annotated float (or tuple of floats) type for a quantity with units.

    Args:
        dimension: A key of :data:`DIMENSIONS`.
        positive: Require a value greater than zero.
        vector: If non-zero, a vector with that many components.
    """
    if dimension not in DIMENSIONS:
        raise KeyError(f"unknown dimension {dimension!r}")
    info = QuantityInfo(dimension, positive, vector)
    base: Any = tuple[float, ...] if vector else float
    return Annotated[base, BeforeValidator(_validator(info)), info]


def format_si(value: float | tuple[float, ...], info: QuantityInfo) -> str:
    """Render an SI value with its unit, for tables and messages."""
    unit = "" if info.dimension == "dimensionless" else f" {info.si}"
    if isinstance(value, tuple):
        return "[" + ", ".join(f"{v:.6g}" for v in value) + "]" + unit
    return f"{value:.6g}{unit}"
