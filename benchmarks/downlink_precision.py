"""Do coarser declared precisions buy a better ratio against CSV+gzip? (No.)

The same six-month lime rollout as ``benchmarks/downlink.py``, encoded without a dictionary
under lime's declared precisions and under coarser attitude, body-rate and observation steps;
CSV+gzip is printed at the same precisions each time (one file, and gzipped per pass window).
A coarser telemetry step leaves more of the observation to its residual (the observation is
re-derived from the quantised telemetry), so the packets hardly shrink while the CSV does.

    .venv/bin/python benchmarks/downlink_precision.py --cache /tmp/dl182.pkl
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from downlink import csv_gzip_bytes, csv_gzip_per_window, encode, layout_of, lime_inputs

ATTITUDE = ("ADCS_EST_ROLL", "ADCS_EST_PITCH", "ADCS_EST_YAW")
RATES = ("ADCS_RATE_X", "ADCS_RATE_Y", "ADCS_RATE_Z")
VARIANTS = (  # label, attitude step [deg], rate step [deg/s] (None: as declared)
    ("as declared", None, None),
    ("attitude 0.1 deg, rates 0.01 deg/s", 0.1, 0.01),
    ("attitude 1 deg, rates 0.1 deg/s", 1.0, 0.1),
)


def main() -> None:
    _, mission, records, plain = lime_inputs()
    n = len(records)
    print(f"{n} records, {plain.pass_interval_s / 3600:g} h windows, no dictionary; bytes per record")
    for label, att, rate in VARIANTS:
        steps = dict(plain.column_step)
        if att is not None:  # the columns are in deg and deg/s (missions/lime.yaml)
            steps.update({c: att for c in ATTITUDE} | {c: rate for c in RATES})
        for obs_step in (plain.observation_step, 10 * plain.observation_step):
            config = plain.model_copy(update={"column_step": steps, "observation_step": obs_step})
            layout = layout_of(mission, config)
            one, per = csv_gzip_bytes(layout, records), csv_gzip_per_window(layout, records, config.pass_interval_s)
            _, _, files = encode(config, layout, records, Path(tempfile.mkdtemp(prefix="precision-")))
            ours = sum(len(b) for _, b in files)
            print(f"  {label:36s} observation step {obs_step:g}: packets {ours / n:5.1f}, CSV+gzip "
                  f"{one / n:6.1f} one file / {per / n:6.1f} per window: {one / ours:.2f}x / {per / ours:.2f}x")
    print(f"load average {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
