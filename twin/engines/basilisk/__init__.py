"""The Basilisk engine (``twin.engine: basilisk``): the twin's interface on the AVS Lab simulator.

Needs the optional extra: ``pip install -e ".[basilisk]"`` (PyPI ``bsk``). Nothing here imports
Basilisk at import time; :mod:`twin.engines.basilisk.sim` does, when an engine is built.

- :mod:`twin.engines.basilisk.sim`: one spacecraft as a Basilisk simulation built from the mission file,
  with no support-data downloads.
- :mod:`twin.engines.basilisk.engine`: :class:`~twin.engines.basilisk.engine.BasiliskEngine`, ``n`` such
  simulations behind :class:`twin.engines.base.Engine`.
"""
