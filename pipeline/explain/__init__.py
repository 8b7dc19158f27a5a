"""Explanations an operator can check: which inputs moved a recommendation, in operator terms.

Modules, one noun each:

* :mod:`~pipeline.explain.groups`: the observation's components grouped into operator
  features (battery %, wheel saturation % per wheel, body rate, sunlit, ...) and their readings.
* :mod:`~pipeline.explain.baseline`: the declared healthy baseline state attributions start from.
* :mod:`~pipeline.explain.attribution`: integrated gradients over any ``probs`` policy (the
  flight bundle's numpy policy on the ground), summed per operator feature.
* :mod:`~pipeline.explain.sanity`: the validation sanity case nearest to an observation.
* :mod:`~pipeline.explain.grid`: the same attribution aggregated over a validation grid (the
  validate report's table and plot).

Everything runs on the ground from the downlinked (normalised) observation; the onboard cycle
does not change.
"""
