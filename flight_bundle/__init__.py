"""The onboard runtime: bundle loading, numpy inference, translator, downlink, updates.

Imports numpy, zstandard, pydantic and small pure libraries only; never a ground package.
"""
