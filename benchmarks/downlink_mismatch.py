"""The prefix codes on flight telemetry noisier than the twin they were trained on.

The codes are trained as the bundle stage trains them, on the clean twin;
the six-month lime rollout of ``benchmarks/downlink.py`` is then sent as it was and with noise
the twin does not have added to some telemetry columns (the sun sensors and the battery
current by default), its observation re-derived from the noisy telemetry by the mission's
translator and the recommendation re-made from it, as onboard. Prints bytes per record with
the codes as a bundle ships them and without them; and the round trip of the shipped packets.

    .venv/bin/python benchmarks/downlink_mismatch.py --cache /tmp/dl182a.pkl [--noise CSS_SUN_X=0.01 ...]
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

import numpy as np
from downlink import (  # benchmarks/downlink.py, same records
    decision_record,
    encode,
    flyer,
    layout_of,
    lime_inputs,
    round_trip_worst,
    train_shipped,
)

#: Column -> standard deviation of the added noise, in the column's own unit.
NOISE = {"CSS_SUN_X": 0.01, "CSS_SUN_Y": 0.01, "CSS_SUN_Z": 0.01, "EPS_BATT_I": 30.0}


def noisy(records, mission, flown_by: str, noise: dict[str, float], seed: int = 0) -> list[dict]:
    """``records`` with Gaussian ``noise`` on those telemetry columns (kept within each column's
    valid range: a reading, not a fault), the observation and the recommendation made again from
    the noisy telemetry."""
    from flight_bundle.translator import Translator

    rng = np.random.default_rng(seed)
    translator = Translator(mission.translator_config, mission.observation_spec)
    policy = flyer(mission, flown_by)
    ranges = {c.column: (c.valid_min / c.si_factor, c.valid_max / c.si_factor)
              for c in mission.translator_config.columns if c.column in noise}
    out = []
    for r in records:
        row = dict(r["telemetry"])
        for column, sigma in noise.items():
            if isinstance(row.get(column), int | float):
                lo, hi = ranges.get(column, (-np.inf, np.inf))
                row[column] = float(np.clip(row[column] + rng.normal(0.0, sigma), lo, hi))
        out.append(decision_record(row, r["cycle"], translator, policy, mission))
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--noise", nargs="*", default=None, metavar="COLUMN=SIGMA",
                    help=f"noise added per column (default: {NOISE})")
    args, mission, records, config = lime_inputs(ap)
    noise = NOISE if args.noise is None else {k: float(v) for k, v in (a.split("=") for a in args.noise)}

    from pipeline.downlink.decode import decode
    from pipeline.downlink.training import TRAIN_DAYS

    tmp = Path(tempfile.mkdtemp(prefix="downlink-mismatch-"))
    codes, _ = train_shipped(mission, config, args.flown_by)
    ship = layout_of(mission, config, codes)
    plain = layout_of(mission, config)
    print(f"codes for {len(codes)} columns trained on {TRAIN_DAYS:g} d of the clean twin; "
          f"noise: " + ", ".join(f"{k} {v:g}" for k, v in noise.items()))
    n = len(records)
    for name, recs in (("as the twin flew it", records), ("with the noise", noisy(records, mission, args.flown_by,
                                                                                   noise))):
        _, _, sent = encode(config, ship, recs, tmp / f"{name}-shipped")
        _, _, plain_sent = encode(config, plain, recs, tmp / f"{name}-plain")
        b = [sum(len(x) for _, x in files) / n for files in (sent, plain_sent)]
        d = decode(packets_in=sent)
        print(f"{name}: {b[0]:.2f} B/record as shipped, {b[1]:.2f} without the prefix codes; "
              f"round trip worst {round_trip_worst(ship, recs, d):.4f} step, damaged {len(d.damaged)}")
    print(f"load average {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
