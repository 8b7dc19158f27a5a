"""Registers the sub-commands that live in their own modules onto :data:`pipeline.cli.app.app`.

Each feature adds one import line here; the modules attach their commands when imported.
The lines stay in the order they were added (one per feature), so import sorting is off.
"""
# ruff: noqa: I001

import pipeline.cli.validate  # noqa: F401  (pipeline validate)
from pipeline.cli import run as run_cmd  # noqa: F401,E402  (pipeline run)
import pipeline.cli.update  # noqa: F401,E402  (pipeline keygen, pipeline update make)
import pipeline.cli.flight  # noqa: F401,E402  (pipeline telemetry, pipeline emulate)
import pipeline.cli.baselines  # noqa: F401,E402  (pipeline baselines)
import pipeline.cli.downlink  # noqa: F401,E402  (pipeline downlink decode|report)
