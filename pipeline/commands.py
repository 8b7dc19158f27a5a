"""Registers the sub-commands that live in their own modules onto :data:`pipeline.cli.app`.

Each feature adds one import line here; the modules attach their commands when imported.
The lines stay in the order they were added (one per feature), so import sorting is off.
"""
# ruff: noqa: I001

import pipeline.validate_cmd  # noqa: F401  (pipeline validate)
from pipeline import run_cmd  # noqa: F401,E402  (pipeline run)
import pipeline.update_cmd  # noqa: F401,E402  (pipeline keygen, pipeline update make)
import pipeline.flight_cmd  # noqa: F401,E402  (pipeline telemetry, pipeline emulate)
import pipeline.baselines_cmd  # noqa: F401,E402  (pipeline baselines)
import pipeline.downlink_cli  # noqa: F401,E402  (pipeline downlink decode|report)
