"""The onboard runtime: bundle loading, numpy inference, translator, downlink, updates.

Imports numpy, zstandard, pydantic and small pure libraries only; never a ground package.
``flight_bundle.load_bundle(path)`` loads and verifies a bundle directory or archive.
"""

from __future__ import annotations

__all__ = ["load_bundle"]


def __getattr__(name: str) -> object:
    # Lazy so that `import flight_bundle.<module>` does no work it does not need.
    if name == "load_bundle":
        from flight_bundle.bundle import load_bundle

        return load_bundle
    raise AttributeError(f"module 'flight_bundle' has no attribute {name!r}")
