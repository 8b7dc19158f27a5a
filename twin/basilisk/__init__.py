"""The Basilisk engine (``twin.engine: basilisk``): the twin's interface on the AVS Lab simulator.

Needs the optional extra: ``pip install -e ".[basilisk]"`` (PyPI ``bsk``). Nothing here imports
Basilisk at import time; :mod:`twin.basilisk.sim` does, when an engine is built.

- :mod:`twin.basilisk.sim`: one spacecraft as a Basilisk simulation built from the mission file,
  with no support-data downloads.
- :mod:`twin.basilisk.engine`: :class:`~twin.basilisk.engine.BasiliskEngine`, ``n`` such
  simulations behind :class:`twin.engine.Engine`.
"""
