"""Validation by sampling: reverse-engineer the black box before it flies.

Modules, one noun each:

* :mod:`~pipeline.validation.sampling`: backgrounds, operator features, grid and region sampling;
  every function takes a ``probs(obs[N, d]) -> [N, n_actions]`` callable.
* :mod:`~pipeline.validation.backgrounds`: background states from nominal twin rollouts.
* :mod:`~pipeline.validation.plots`: the sampled / argmax / blended PNGs.
* :mod:`~pipeline.validation.checks`: sanity cases, responsiveness, monotone response,
  randomised weights, numpy-vs-torch parity.
* :mod:`~pipeline.validation.survival`: the agent against always-X and rule-based baselines.
* :mod:`~pipeline.validation.report`: the gate, ``report.json`` and ``report.md``.

The gate the bundle stage obeys is ``report["gate"] = {"passed": bool, "reasons": [str],
"checks": {name: bool}}`` in ``validate/report.json`` (read it with
:func:`pipeline.validation.report.read_gate`).
"""
