"""The trained tables a flight bundle ships for its downlink: prefix codes and a zstd dictionary.

The decision tiers' packets are small (one 6 h window of one tier, ~1-2 kB of column body), too
small for zstd to learn much within one packet; a dictionary trained on bodies of the same
layout gives it the byte statistics up front. The bundle stage trains one from the twin: a
seeded rollout of the mission (``downlink.train_time``, chained episodes from
:data:`TRAIN_SEED`) flown by the bundle's own policy, fed through the bundle's own
:class:`~flight_bundle.runtime.Runtime` into a plain (dictionary-free) encoder that keeps its
column bodies, then ``zstandard.train_dictionary``. Same bundle, same mission: same bytes.

Before the dictionary, the same rollout trains the prefix codes (``downlink.codes.json``,
:mod:`flight_bundle.downlink.prefix`): per column, a Huffman code of the classes of its
residuals, kept for the columns it would code at more than :data:`CODE_THRESHOLD_BITS` a value
(attitude, rates, GPS, battery, the drift probability...); the dictionary is then trained on
the bodies as they are sent with those codes.

The encoder onboard loads it from the bundle (:func:`flight_bundle.downlink.sink_for_bundle`),
each packet's zstd frame names its id, and the ground decoder takes it from the bundle
(``pipeline downlink decode --bundle DIR``).
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from schemas.settings import DownlinkSettings

#: [d] Twin time the tables are trained on by default (the mission setting ``downlink.train_time``'s
#: default: the prefix codes need weeks to see the classes a column takes; the dictionary alone
#: was as good after a week).
TRAIN_DAYS = DownlinkSettings().train_time / 86400.0
#: Seed of the first training episode (the next ones count up from it).
TRAIN_SEED = 20261214
#: Dictionary size [B] (zstd's own default is 110 kB; 4 kB is plenty for these bodies).
DICTIONARY_BYTES = 4096
#: Fewer bodies than this and no dictionary is trained (zstd needs samples to learn from).
MIN_SAMPLES = 16
#: [bit/value] A column whose trained prefix code costs no more than this is left to zstd
#: (six-month lime, agent-flown, 7-day codes, whole packets at 0 / 1 / 1.1 / 1.6 / 2.5: 25.22 / 25.16 /
#: 25.30 / 25.48 / 25.82 B/record; 27.2 with no codes: ``benchmarks/downlink.py --code-threshold``).
CODE_THRESHOLD_BITS = 1.0
#: Fewer coded values than this in training and a column gets no code.
MIN_CODE_VALUES = 256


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


def train_codes(layout: Any, inputs: Sequence[tuple], threshold_bits: float = CODE_THRESHOLD_BITS
                ) -> dict[str, list[int]]:
    """Prefix codes (``{field name: lengths}``) from what an encoder's bodies were made of
    (:attr:`flight_bundle.downlink.encoder.Encoder.collect_inputs` of a code-free layout)."""
    import numpy as np

    from flight_bundle.downlink import prefix, wire
    from pipeline.downlink import prefix_codes as downlink_prefix

    counts: dict[tuple[int, int], np.ndarray] = {}
    for apid, ints, _specials, _strings, choice, base in inputs:
        if len(ints) <= wire.HEADS:
            continue
        _, u = wire.sent_residuals(ints, (), choice, base)
        cls = prefix.classes(u[wire.HEADS:])
        for c in range(u.shape[1]):
            key = (apid, c)
            counts[key] = counts.get(key, 0) + np.bincount(cls[:, c], minlength=prefix.CLASSES)
    out: dict[str, list[int]] = {}
    for stream in layout.streams:
        for c, f in enumerate(stream.fields):
            if f.key in ("cycle", "basis"):  # in every stream, under one name; next to free anyway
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
    size: int = DICTIONARY_BYTES,
) -> tuple[bytes | None, int, dict[str, list[int]]]:
    """Train the bundle's prefix codes (none when its settings say ``prefix_codes: false``) and
    dictionary; returns the dictionary (None if too little to train on), the number of column
    bodies it was trained on and the codes.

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
    layout = layout_for_bundle(bundle, config, codes={})
    clock = _LastTime()
    with tempfile.TemporaryDirectory(prefix="zdict-") as tmp:
        encoder = Encoder(config, Path(tmp), layout, fsync=False)
        encoder.collect_inputs = []
        runtime = Runtime(bundle, encoder, clock=clock)
        for row in twin_telemetry(mission, bundle.policy, days, seed):
            clock.see(row, bundle.translator.columns)
            runtime.cycle(row)
        encoder.close()
    with_codes = config.model_copy(update={"use_dictionary": True})
    threshold = CODE_THRESHOLD_BITS if config.prefix_codes else math.inf  # inf: no column coded
    zdict, codes = train_tables(encoder.collect_inputs, layout,
                                lambda c: layout_for_bundle(bundle, with_codes, codes=c), config.zstd_level, size,
                                threshold)
    return zdict, len(encoder.collect_inputs), codes


def train_tables(
    inputs: Sequence[tuple], layout: Any, coded_layout: Callable[[dict[str, list[int]]], Any], level: int,
    size: int = DICTIONARY_BYTES, threshold_bits: float = CODE_THRESHOLD_BITS,
) -> tuple[bytes | None, dict[str, list[int]]]:
    """The prefix codes (:func:`train_codes`) and the zstd dictionary trained on the bodies as
    the coded layout sends them, from what a code-free encoder's bodies were made of.

    Args:
        inputs: :attr:`flight_bundle.downlink.encoder.Encoder.collect_inputs` of an encoder
            of ``layout``.
        layout: The code-free layout.
        coded_layout: The layout with the codes ``{field name: lengths}`` it is given.
        level: zstd level.
        size: Dictionary size [B].
        threshold_bits: See :func:`train_codes`.
    """
    from flight_bundle.downlink import predict, prefix, wire

    codes = train_codes(layout, inputs, threshold_bits)
    coded = coded_layout(codes)
    streams = {s.apid: (predict.relations(s.fields), prefix.stream_codes(s.fields)) for s in coded.streams}
    # the bodies as the coded layout sends them (the same predictor choices: codes only change
    # how residuals are written)
    bodies = [wire.encode_body(ints, specials, strings, streams[apid][0], choice, base, streams[apid][1])
              for apid, ints, specials, strings, choice, base in inputs]
    return train(bodies, level, size), codes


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
