"""One pass window of decision records -> tier packets within the pass's byte budget.

At the window's end every tier is quantised and encoded column-wise (:mod:`flight_bundle.downlink.codec`);
if the packets exceed ``byte_budget_per_pass``, the lowest tier keeps only every k-th record, k
growing until the window fits or the tier is down to one record, before the next tier up is
touched. Each packet carries its tier's k and the window's first cycle and size, so the ground
can list what was thinned. The observation tier is sent as its residual against the
re-derivation from the quantised telemetry (:mod:`flight_bundle.downlink.derive`) wherever that
telemetry is sent too.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import zstandard

import flight_bundle.downlink.codec as codec
import flight_bundle.downlink.prefix as prefix
import flight_bundle.downlink.wire as wire
from flight_bundle.downlink.derive import Deriver
from schemas.errors import PacketError
from schemas.packet import PacketConfig, StreamLayout

#: The tier packets of a window by APID: ``(time of the first record, user data)`` each.
Packets = dict[int, list[tuple[float, bytes]]]


class Stream:
    """One tier: its preallocated column buffer and how a record fills a row of it."""

    def __init__(self, layout: StreamLayout, steps: np.ndarray):
        self.layout = layout
        self.steps = steps
        self.scalars: list[tuple[int, str, dict | None]] = []  # (column, record key, enum)
        self.segments: list[tuple] = []  # (a, b, source, keys, getter of the keys' values)
        self.residual_cols = np.array(
            [i for i, f in enumerate(layout.fields) if f.residual], dtype=np.int64)
        self.basis_col: int | None = None
        self.tlm: list[tuple[int, str]] = []  # (column, telemetry column name)
        keys = [f.key for f in layout.fields]
        self.time_col = keys.index("time_s") if "time_s" in keys else None
        self.head_bases = codec.head_bases(layout.fields)
        self.codes = prefix.stream_codes(layout.fields)
        self.buf = np.zeros((0, len(keys)))  # the window's rows, filled at the flush
        self.flat = np.zeros(len(keys), np.int64)  # each column's place in the flat record row
        self.n = 0
        self.problems: list[list[str]] = []
        self.bytes_per_record = 0.0

    @property
    def has_problems(self) -> bool:
        """The stream holding ``time_s`` (tier 0) also carries the translator's problems."""
        return self.time_col is not None


@dataclass
class Prepared:
    """One window of one stream, quantised once per flush."""

    ints: np.ndarray
    specials: codec.Specials
    problems: list[list[str]]
    times: np.ndarray | None
    special_rows: np.ndarray  # rows holding any special cell
    qder: np.ndarray | None = None  # re-derived observation (steps), residual columns
    ok: np.ndarray | None = None  # rows whose residual can be sent, telemetry permitting


class Window:
    """Encodes one window of every tier into packets that fit the pass's byte budget.

    Args:
        config: The packet settings (sizes, budget, zstd level).
        streams: The tiers, their window's rows filled (``buf``, ``n``, ``problems``).
        deriver: The observation's re-derivation from the telemetry, None without residuals.
        obs_index: Observation component name -> index in the derivation's output.
        first_cycle: The window's first cycle (the tier header's).
        window_start: [s] Start of the window (the time of a tier without ``time_s``).
    """

    def __init__(
        self, config: PacketConfig, streams: Sequence[Stream], deriver: Deriver | None,
        obs_index: dict[str, int], first_cycle: int | None, window_start: float | None,
        compressor: zstandard.ZstdCompressor, collect_inputs: list[tuple] | None = None,
    ):
        self.config = config
        self.streams = list(streams)
        self.deriver = deriver
        self.obs_index = obs_index
        self.tlm_names = [name for s in self.streams for _, name in s.tlm]
        self.first_cycle = first_cycle
        self.window_start = window_start
        self.compressor = compressor
        self.collect_inputs = collect_inputs

    def encode(self, fixed_bytes: int) -> tuple[Packets, dict[int, int], int]:
        """The tiers' packets, each tier's k and the bytes spent, ``fixed_bytes`` (events, meta,
        their headers) counted against the budget first."""
        n = self.streams[0].n
        budget = self.config.byte_budget_per_pass
        prep = [self.prepare(s) for s in self.streams]
        self.derive(prep)
        thin = {s.layout.apid: 1 for s in self.streams}
        packets: Packets = {}
        tlm_apids = {s.layout.apid for s in self.streams if s.tlm}

        def build(changed: int | None = None) -> None:
            bases = [self.basis(s, p, thin) for s, p in zip(self.streams, prep, strict=True)]
            mats = [self.tier_ints(s, p, b) for s, p, b in zip(self.streams, prep, bases, strict=True)]
            choices = None
            if changed is None and n:  # nothing thinned yet: every tier's predictors in one pass
                choices = codec.residuals_many(mats)
            for j, (s, p) in enumerate(zip(self.streams, prep, strict=True)):
                apid = s.layout.apid
                dependent = len(s.residual_cols) and changed in tlm_apids
                if changed is None or apid == changed or dependent:
                    basis = bases[j]
                    packets[apid] = self.tier_packets(s, p, thin[apid], basis, mats[j],
                                                      choices[j] if choices else None)
                    if basis is not None and basis.any() and not basis[:: thin[apid]].all():
                        # Telemetry thinned: rows alternating between residual and full
                        # values spoil the predictors; send the window in full if smaller.
                        full = self.tier_packets(s, p, thin[apid], np.zeros_like(basis))
                        if sum(len(u) for _, u in full) < sum(len(u) for _, u in packets[apid]):
                            packets[apid] = full

        def total() -> int:
            tiers = sum(len(u) for ps in packets.values() for _, u in ps)
            count = sum(len(ps) for ps in packets.values())
            return tiers + count * wire.OVERHEAD + fixed_bytes

        build()
        for s in reversed(self.streams):  # lowest priority (highest tier number) first
            apid = s.layout.apid
            while total() > budget and thin[apid] < n:
                size = sum(len(u) + wire.OVERHEAD for _, u in packets[apid])
                want = size - (total() - budget)
                k = thin[apid]
                guess = math.ceil(k * size / want) if want > 0 else n
                thin[apid] = min(n, max(k + 1, guess))
                build(apid)
            if total() <= budget:
                break
        return packets, thin, total()

    @staticmethod
    def prepare(s: Stream) -> Prepared:
        values = s.buf[: s.n]
        ints, specials = codec.quantise(values, s.steps)
        times = values[:, s.time_col] if s.time_col is not None else None
        return Prepared(ints, specials, list(s.problems), times, np.unique(specials[0]))

    def derive(self, prep: list[Prepared]) -> None:
        """Re-derive the observation from the quantised telemetry, as the ground will."""
        if self.deriver is None:
            return
        n = self.streams[0].n
        tlm = np.full((n, len(self.tlm_names)), np.nan)
        tlm_bad = np.zeros(n, bool)
        j = 0
        for s, p in zip(self.streams, prep, strict=True):
            if not s.tlm:
                continue
            cols = np.array([c for c, _ in s.tlm])
            tlm[:, j : j + len(cols)] = p.ints[:, cols] * s.steps[cols]
            j += len(cols)
            r, c, _, _ = p.specials
            tlm_bad[r[np.isin(c, cols)]] = True
        derived = self.deriver.derive(tlm)
        for s, p in zip(self.streams, prep, strict=True):
            if not len(s.residual_cols):
                continue
            comps = [self.obs_index[s.layout.fields[c].key.partition("/")[2]]
                     for c in s.residual_cols]
            with np.errstate(invalid="ignore", over="ignore"):
                scaled = derived[:, comps] / s.steps[s.residual_cols]
                good = np.isfinite(scaled) & (np.abs(scaled) < 2.0**60)
            ok = good.all(axis=1) & ~tlm_bad
            r, c, _, _ = p.specials
            ok[r[np.isin(c, s.residual_cols)]] = False
            p.qder = np.where(good, np.rint(np.where(good, scaled, 0.0)), 0.0).astype(np.int64)
            p.ok = ok

    def basis(self, s: Stream, p: Prepared, thin: dict[int, int]) -> np.ndarray | None:
        """Rows of ``s`` sent as residuals: derivable, and their telemetry is sent too."""
        if p.ok is None:
            return None
        rows = np.arange(len(p.ok))
        kept = p.ok.copy()
        for t in self.streams:
            if t.tlm:
                kept &= rows % thin[t.layout.apid] == 0
        return kept

    @staticmethod
    def tier_ints(s: Stream, p: Prepared, basis: np.ndarray | None) -> np.ndarray:
        """The integers a tier sends: residual rows (``basis``) hold ``q - q(derived)``."""
        ints = p.ints
        if basis is not None:
            ints = ints.copy()
            rc = s.residual_cols
            ints[:, rc] = np.where(basis[:, None], ints[:, rc] - p.qder, ints[:, rc])
            ints[:, s.basis_col] = basis
        return ints

    def tier_packets(
        self, s: Stream, p: Prepared, k: int, basis: np.ndarray | None,
        ints: np.ndarray | None = None, choice: codec.Choice | None = None,
    ) -> list[tuple[float, bytes]]:
        """The packets of one tier; ``choice`` (its predictors over the whole window) is used
        when one packet holds the whole window unthinned."""
        if ints is None:
            ints = self.tier_ints(s, p, basis)
        n_all = len(ints)
        idx = np.arange(0, n_all, k)
        header = (self.first_cycle or 0) & 0xFFFFFFFF, n_all
        out: list[tuple[float, bytes]] = []
        limit = self.config.max_packet_bytes - wire.OVERHEAD
        start = 0
        guess = max(1, int(limit / s.bytes_per_record)) if s.bytes_per_record else len(idx)
        while start < len(idx):
            n = min(guess, len(idx) - start, 0xFFFF)
            t0 = float(p.times[idx[start]]) if p.times is not None else self.window_start or 0.0
            while True:
                sel = idx[start : start + n]
                whole = choice if k == 1 and n == n_all else None
                ud = self.tier_user_data(s, p, ints[sel], sel, k, header, t0, whole)
                if len(ud) <= limit or n == 1:
                    break
                n = max(1, min(n - 1, int(n * limit / len(ud) * 0.97)))
            if len(ud) > limit:
                raise PacketError(
                    f"downlink encoder: one record of tier {s.layout.tier} needs {len(ud)} B, more "
                    f"than max_packet_bytes {self.config.max_packet_bytes} minus "
                    f"{wire.OVERHEAD} B of headers; raise max_packet_bytes"
                )
            out.append((t0, ud))
            start += n
            if n > 4:  # learn the packing from full packets; short tails say little
                s.bytes_per_record = len(ud) / n / 0.97
            guess = n
        return out

    def tier_user_data(self, s: Stream, p: Prepared, ints, sel, k, header, t0, choice=None) -> bytes:
        specials: codec.Specials | None = None
        r, c, code, v = p.specials
        if len(r):
            first, last = int(sel[0]), int(sel[-1])
            m = (r >= first) & (r <= last) & ((r - first) % k == 0)
            if m.any():
                specials = ((r[m] - first) // k, c[m], code[m], v[m])
        strings = []
        if p.problems:
            strings = [(j, p.problems[i]) for j, i in enumerate(sel.tolist()) if p.problems[i]]
        base = codec.head_base_matrix(s.head_bases, ints.shape[1], np.array([wire.cuc_seconds(t0)]),
                                     np.array([header[0]]))[0]
        if self.collect_inputs is not None and choice is None:
            choice = codec.residuals(ints)  # kept: what the body sends
        body = codec.encode_body(ints, specials, strings, choice, base, s.codes)
        if self.collect_inputs is not None:
            self.collect_inputs.append((s.layout.apid, ints, specials, strings, choice, base))
        return wire.TIER_HEADER.pack(0, min(k, 0xFFFF), header[0], header[1]) + self.compressor.compress(body)
