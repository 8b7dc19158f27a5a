"""Re-derive the observation from decoded telemetry, over a window of records.

The observation tier is a deterministic function of the telemetry tier through the bundle's
translator, so the encoder sends only the residual ``q(observation) - q(derive(telemetry))``
(``q``: quantised to the observation step) and the ground, which has the same translator config
in the layout, adds ``q(derive(telemetry))`` back. Both ends run this module on the *quantised*
telemetry (integer steps times the step, what the ground decodes), so the residual of a
consistent record is 0 and the observation still decodes to within half its step whatever the
translator did: a record the translator treated differently only costs a larger residual.

The arithmetic is the onboard translator's own (:class:`flight_bundle.derivation.Derivation`);
this module only lays a telemetry matrix out as its signals. A row it cannot derive comes out
NaN and the encoder sends that row's observation in full. Unit-free and numpy-only (onboard rule).
"""

from __future__ import annotations

import numpy as np

from flight_bundle.conversions import state_table
from flight_bundle.derivation import Derivation
from schemas.specs import ObservationSpec
from schemas.telemetry import SIGNALS, STATE_VALUES, TranslatorColumn, TranslatorConfig


def states_of(col: TranslatorColumn, codes: np.ndarray) -> np.ndarray:
    """The onboard value of each raw state code (NaN for ``unknown`` and undeclared codes)."""
    if col.threshold is not None:
        values = STATE_VALUES[col.signal.split("[")[0]]
        return np.where(codes >= col.threshold, values[col.above], values[col.below])
    out = np.full(codes.shape, np.nan)
    for code, value in state_table(col).items():
        out[codes == code] = np.nan if value is None else value
    return out


class Deriver:
    """``rows x telemetry columns`` (each column's own unit) -> ``rows x observation`` (normalised).

    Args:
        config: The bundle's translator config (columns with SI factors, battery, wheels).
        spec: The observation spec.
        columns: Telemetry column names in the order of the input matrix's columns.
    """

    def __init__(self, config: TranslatorConfig, spec: ObservationSpec, columns: list[str]):
        self.derivation = Derivation(config, spec)
        by_name = {c.column: c for c in config.columns}
        self._slots: list[tuple[int, str, int, float]] = []  # (input column, signal, index, si)
        self._counts: dict[str, int] = {}
        self._offsets: dict[int, float] = {}  # input column -> SI offset (affine units)
        self._maps: dict[int, TranslatorColumn] = {}  # input column -> its state codes
        for j, name in enumerate(columns):
            col = by_name.get(name)
            if col is None or col.carried:  # housekeeping and flags feed no signal
                continue
            sig, _, rest = col.signal.partition("[")
            self._counts[sig] = SIGNALS[sig][1] or config.n_wheels
            self._slots.append((j, sig, int(rest[:-1]) if rest else 0, col.si_factor))
            if col.si_offset:
                self._offsets[j] = col.si_offset
            if col.states or col.threshold is not None:
                self._maps[j] = col
        self._si = np.ones(len(columns))
        for j, _, _, si in self._slots:
            self._si[j] = si
        # A signal whose components are consecutive input columns in index order is a view of
        # the SI matrix (no copy); any other gets its own array, NaN where no column feeds it.
        self._views: dict[str, int] = {}
        for name, count in self._counts.items():
            mine = [(j, index) for j, sig, index, _ in self._slots if sig == name]
            j0 = mine[0][0]
            if [index for _, index in mine] == list(range(count)) and [j for j, _ in mine] == list(
                range(j0, j0 + count)
            ) and not any(j in self._offsets or j in self._maps for j, _ in mine):
                self._views[name] = j0

    def derive(self, tlm: np.ndarray) -> np.ndarray:
        """The normalised observation of every row (NaN where a row cannot be derived).

        ``rows x telemetry columns`` in, ``rows x observation`` out (a transposed view of
        :meth:`derive_columns`, which does the work).
        """
        return self.derive_columns(np.asarray(tlm).T).T

    def derive_columns(self, columns: np.ndarray, overwrite: bool = False) -> np.ndarray:
        """``telemetry columns x rows`` -> ``observation components x rows``.

        Column-major throughout: every signal and feature is a contiguous row of values.
        ``overwrite``: convert ``columns`` to SI in place (saves a copy of the telemetry).
        """
        return self.derivation.observation(_Signals(self, columns, overwrite), columns.shape[1])


class _Signals(dict):
    """The telemetry's signals in SI (``k x rows`` each) for :meth:`Derivation.observation`,
    each converted when a feature first reads it: a signal no feature reads is never converted,
    and one whose SI factors are all 1 is the input's own rows (``x * 1.0`` is ``x``). A signal
    no column feeds raises KeyError (its feature is skipped). ``overwrite``: convert in place."""

    def __init__(self, deriver: Deriver, columns: np.ndarray, overwrite: bool) -> None:
        super().__init__()
        self._d, self._columns, self._overwrite = deriver, columns, overwrite

    def __contains__(self, name: object) -> bool:
        return dict.__contains__(self, name) or name in self._d._counts

    def __missing__(self, name: str) -> np.ndarray:
        d, cols = self._d, self._columns
        count = d._counts[name]
        if name in d._views:  # consecutive input rows: a view, scaled unless every factor is 1
            a = d._views[name]
            block, factor = cols[a : a + count], d._si[a : a + count, None]
            value = block if (factor == 1.0).all() else np.multiply(
                block, factor, out=block if self._overwrite else None)
        else:  # its own array, NaN where no column feeds it
            value = np.full((count, cols.shape[1]), np.nan)
            for j, sig, index, si in d._slots:
                if sig == name:
                    if j in d._maps:
                        value[index] = states_of(d._maps[j], cols[j])
                        continue
                    np.multiply(cols[j], si, out=value[index])
                    if j in d._offsets:
                        value[index] += d._offsets[j]
        self[name] = value
        return value
