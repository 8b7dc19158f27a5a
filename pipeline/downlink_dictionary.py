"""The zstd dictionary a flight bundle ships for its downlink (``downlink.zdict``).

The decision tiers' packets are small (one 6 h window of one tier, ~1-2 kB of column body), too
small for zstd to learn much within one packet; a dictionary trained on bodies of the same
layout gives it the byte statistics up front. The bundle stage trains one from the twin: a
short seeded rollout of the mission (:data:`TRAIN_DAYS`, chained episodes from
:data:`TRAIN_SEED`) flown by the bundle's own policy, fed through the bundle's own
:class:`~flight_bundle.runtime.Runtime` into a plain (dictionary-free) encoder that keeps its
column bodies, then ``zstandard.train_dictionary``. Same bundle, same mission: same bytes.

The encoder onboard loads it from the bundle (:func:`flight_bundle.downlink.sink_for_bundle`),
each packet's zstd frame names its id, and the ground decoder takes it from the bundle
(``pipeline downlink decode --bundle DIR``).
"""

from __future__ import annotations

import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

#: [d] Twin time the dictionary is trained on (a week gives as much as a month: 33.0 vs 32.9 B/record
#: on the six-month lime benchmark, 35.1 without).
TRAIN_DAYS = 7.0
#: Seed of the first training episode (the next ones count up from it).
TRAIN_SEED = 20261214
#: Dictionary size [B] (zstd's own default is 110 kB; 4 kB is plenty for these bodies).
DICTIONARY_BYTES = 4096
#: Fewer bodies than this and no dictionary is trained (zstd needs samples to learn from).
MIN_SAMPLES = 16


def train(bodies: Sequence[bytes], level: int, size: int = DICTIONARY_BYTES) -> bytes | None:
    """A zstd dictionary of ``size`` bytes from column bodies; None when there are too few."""
    import zstandard

    if len(bodies) < MIN_SAMPLES:
        return None
    try:
        return zstandard.train_dictionary(size, list(bodies), level=level).as_bytes()
    except zstandard.ZstdError:  # too little or too uniform data to train on
        return None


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


def train_for_bundle(
    bundle: Any, mission: Any, days: float = TRAIN_DAYS, seed: int = TRAIN_SEED,
    size: int = DICTIONARY_BYTES,
) -> tuple[bytes | None, int]:
    """Train the bundle's dictionary; returns it (None if too little to train on) and the
    number of column bodies it was trained on.

    Args:
        bundle: The loaded bundle (without a dictionary): its policy, runtime and packet
            settings make the bodies exactly as the flight encoder would.
        mission: The mission whose twin flies the training rollout.
        days: [d] Twin time to train on.
        seed: Seed of the first episode.
        size: Dictionary size [B].
    """
    from flight_bundle.downlink import Encoder, config_for_bundle, layout_for_bundle
    from flight_bundle.runtime import Runtime

    config = config_for_bundle(bundle).model_copy(update={"use_dictionary": False})
    layout = layout_for_bundle(bundle, config)
    clock = _LastTime()
    with tempfile.TemporaryDirectory(prefix="zdict-") as tmp:
        encoder = Encoder(config, Path(tmp), layout, fsync=False)
        encoder.collect_bodies = []
        runtime = Runtime(bundle, encoder, clock=clock)
        for row in twin_telemetry(mission, bundle.policy, days, seed):
            clock.see(row, bundle.translator.columns)
            runtime.cycle(row)
        encoder.close()
    bodies = encoder.collect_bodies
    return train(bodies, config.zstd_level, size), len(bodies)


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
