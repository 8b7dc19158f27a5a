"""The trained table a flight bundle ships for its downlink: the prefix codes.

Attitude, rates, GPS and battery residuals are close to noise at their declared precision;
a code fitted to each column's distribution sends them in fewer bits than byte planes and
zstd. The bundle stage trains the codes from the twin: a seeded rollout of the mission
(``downlink.train_time``, chained episodes from :data:`TRAIN_SEED`) flown by the bundle's own
policy, fed through the bundle's own :class:`~flight_bundle.runtime.Runtime` into a code-free
encoder that keeps what its column bodies were made of; per column, a Huffman code of the
classes of its residuals (``downlink.codes.json``, :mod:`flight_bundle.downlink.prefix`), kept
for the columns it would code at more than :data:`CODE_THRESHOLD_BITS` a value. Same bundle,
same mission: same codes. The encoder onboard reads them from the bundle's layout
(:func:`flight_bundle.downlink.sink_for_bundle`), and the ground from the meta packets.
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from schemas.settings import DownlinkSettings

#: [d] Twin time the codes are trained on by default (the mission setting
#: ``downlink.train_time``'s default: the codes need weeks to see the classes a column takes).
TRAIN_DAYS = DownlinkSettings().train_time / 86400.0
#: Seed of the first training episode (the next ones count up from it).
TRAIN_SEED = 20261214
#: [bit/value] A column whose trained prefix code costs no more than this is left to zstd
#: (``benchmarks/downlink.py --code-threshold`` prints the bytes at another).
CODE_THRESHOLD_BITS = 1.0
#: Fewer coded values than this in training and a column gets no code.
MIN_CODE_VALUES = 256


def twin_telemetry(mission: Any, policy: Any, days: float, seed: int) -> Iterator[dict[str, Any]]:
    """Telemetry records of seeded twin episodes flown by ``policy``, chained (record time
    continuing) until ``days`` of decisions are reached."""
    from pipeline.telemetry_writer import rollout_records

    want = int(days * 86400.0 / mission.episode.decision_interval)
    time_cols = [(c.column, c.si_factor) for c in mission.translator_config.columns
                 if c.signal == "time"]
    sent, offset_s = 0, 0.0
    while sent < want:
        rows = rollout_records(mission, seed=seed, duration_s=days * 86400.0, policy=policy)
        last_s = offset_s
        for row in rows[: want - sent]:
            row = dict(row)
            for column, si in time_cols:
                if isinstance(row.get(column), int | float):
                    last_s = row[column] * si + offset_s
                    row[column] = last_s / si
            yield row
        sent += min(len(rows), want - sent)
        offset_s = last_s + mission.episode.decision_interval
        seed += 1


def train_codes(layout: Any, inputs: Sequence[tuple], threshold_bits: float = CODE_THRESHOLD_BITS
                ) -> dict[str, list[int]]:
    """Prefix codes (``{field name: lengths}``) from what an encoder's bodies were made of
    (:attr:`flight_bundle.downlink.encoder.Encoder.collect_inputs` of a code-free layout)."""
    import numpy as np

    from flight_bundle.downlink import codec, prefix
    from pipeline.downlink import prefix_codes as downlink_prefix

    counts: dict[tuple[int, int], np.ndarray] = {}
    for apid, ints, _specials, _strings, choice, base in inputs:
        if len(ints) <= codec.HEADS:
            continue
        _, u = codec.sent_residuals(ints, choice, base)
        cls = prefix.classes(u[codec.HEADS:])
        for c in range(u.shape[1]):
            key = (apid, c)
            counts[key] = counts.get(key, 0) + np.bincount(cls[:, c], minlength=prefix.CLASSES)
    out: dict[str, list[int]] = {}
    for stream in layout.streams:
        for c, f in enumerate(stream.fields):
            if f.key in ("cycle", "basis") or f.kind == "enum":  # next to free, or rare changes: zstd's
                continue
            n = counts.get((stream.apid, c))
            if n is None or n.sum() < MIN_CODE_VALUES:
                continue
            lengths = downlink_prefix.train_lengths(n, threshold_bits)
            if lengths is not None:
                out[f.name] = list(lengths)
    return out


def train_for_bundle(
    bundle: Any, mission: Any, days: float = TRAIN_DAYS, seed: int = TRAIN_SEED,
) -> tuple[int, dict[str, list[int]]]:
    """Train the bundle's prefix codes (none when its settings say ``prefix_codes: false``);
    returns the number of column bodies they were trained on and the codes.

    Args:
        bundle: The loaded bundle (without codes): its policy, runtime and packet settings make
            the bodies exactly as the flight encoder would.
        mission: The mission whose twin flies the training rollout.
        days: [d] Twin time to train on.
        seed: Seed of the first episode.
    """
    from flight_bundle.downlink import Encoder, config_for_bundle, layout_for_bundle
    from flight_bundle.runtime import Runtime

    config = config_for_bundle(bundle)
    layout = layout_for_bundle(bundle, config, codes={})
    clock = _LastTime()
    with tempfile.TemporaryDirectory(prefix="codes-") as tmp:
        encoder = Encoder(config, Path(tmp), layout, fsync=False)
        encoder.collect_inputs = []
        runtime = Runtime(bundle, encoder, clock=clock)
        for row in twin_telemetry(mission, bundle.policy, days, seed):
            clock.see(row, bundle.translator.columns)
            runtime.cycle(row)
        encoder.close()
    threshold = CODE_THRESHOLD_BITS if config.prefix_codes else math.inf  # inf: no column coded
    return len(encoder.collect_inputs), train_codes(layout, encoder.collect_inputs, threshold)


class _LastTime:
    """The runtime's clock on the ground: the last record's time, not the wall."""

    def __init__(self) -> None:
        self.t = 0.0

    def see(self, row: dict[str, Any], columns: Any) -> None:
        for c in columns:
            if c.signal == "time" and isinstance(row.get(c.column), int | float):
                self.t = float(row[c.column]) * c.si_factor
                return

    def __call__(self) -> float:
        return self.t
