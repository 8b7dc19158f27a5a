"""The SatNOGS community's beacon decoders (``satnogs-decoders``), imported only here, lazily.

``satnogs-decoders`` is AGPL-3.0 and an optional ground extra (``pip install '.[satnogs]'``):
nothing outside :mod:`pipeline.beacons` imports it, and only when frames are decoded. Each
decoder is a Kaitai Struct class, ``satnogsdecoders.decoder.<Name>.from_bytes(frame)``; its
docstring lists the fields it reports (``:field name: path``), which ``get_fields`` flattens
into ``{name: value}``, leaving out the fields a frame does not carry (another beacon type, a
value flagged as not measured).
"""

from __future__ import annotations

import difflib
import re
from dataclasses import dataclass
from typing import Any

from schemas.errors import ConfigError, Problem

EXTRA = "satnogs"
_INSTALL = f"pip install '.[{EXTRA}]'"


def _module() -> Any:
    try:
        from satnogsdecoders import decoder
    except ImportError as exc:
        raise ConfigError([Problem(
            "beacons", "", f"the SatNOGS decoders are not installed ({exc}); they are the "
            f"optional extra {EXTRA!r} (AGPL-3.0): {_INSTALL}")]) from exc
    return decoder


def decoder_names() -> list[str]:
    """The class names of every decoder the installed ``satnogs-decoders`` ships."""
    from kaitaistruct import KaitaiStruct

    module = _module()
    return sorted(
        name for name, obj in vars(module).items()
        if isinstance(obj, type) and issubclass(obj, KaitaiStruct) and obj is not KaitaiStruct
    )


@dataclass(frozen=True)
class Decoder:
    """One decoder class with the fields its docstring declares.

    Attributes:
        name: The class name (``Cpsat``).
        cls: The Kaitai Struct class.
        version: The installed ``satnogs-decoders`` version.
    """

    name: str
    cls: type
    version: str

    def declared_fields(self) -> list[str]:
        """The field names the decoder declares; a ``___`` in a name stands for an index."""
        return [field for field, _ in _module().FIELD_REGEX.findall(self.cls.__doc__ or "")]

    def unknown_fields(self, fields: list[str]) -> dict[str, str]:
        """The names in ``fields`` the decoder never reports: {name: did-you-mean hint}."""
        declared = self.declared_fields()
        exact = set(declared)
        patterns = [re.compile("^" + re.escape(f).replace("___", r"_\d+_") + "$")
                    for f in declared if "___" in f]
        out = {}
        for field in fields:
            if field in exact or any(p.match(field) for p in patterns):
                continue
            close = difflib.get_close_matches(field, declared, n=1, cutoff=0.6)
            out[field] = f"; did you mean {close[0]!r}?" if close else ""
        return out

    def fields(self, data: bytes) -> dict[str, Any]:
        """The fields of one frame, as ``get_fields`` flattens them.

        Raises:
            ValueError: the frame does not decode, with the decoder's reason.
        """
        module = _module()
        try:
            struct = self.cls.from_bytes(data)
            return module.get_fields(struct)
        except Exception as exc:  # a third-party parser over received bytes: any failure is the frame's
            reason = str(exc).strip() or "no detail"
            raise ValueError(f"{self.name} cannot decode it ({type(exc).__name__}: "
                             f"{reason[:160]})") from exc


def load_decoder(name: str, where: str = "--decoder") -> Decoder:
    """The decoder called ``name`` (case-insensitive: ``cpsat`` is ``Cpsat``).

    Raises:
        ConfigError: the extra is not installed, or no decoder has that name (with a
            did-you-mean).
    """
    module = _module()
    import satnogsdecoders

    names = decoder_names()
    by_lower = {n.lower(): n for n in names}
    key = name.strip().replace("_", "").replace("-", "").lower()
    if key not in by_lower:
        close = difflib.get_close_matches(key, list(by_lower), n=3, cutoff=0.6)
        hint = f"; did you mean {', '.join(repr(by_lower[c]) for c in close)}?" if close else ""
        raise ConfigError([Problem("beacons", where, f"no SatNOGS decoder {name!r}{hint} "
                                                     f"({len(names)} decoders installed)")])
    real = by_lower[key]
    return Decoder(real, getattr(module, real), str(satnogsdecoders.__version__))
