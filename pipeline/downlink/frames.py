"""Decoded integers -> tidy polars frames: one stream's rows, the observation restored from
its residual, every column scaled to its unit and named with it (``tlm.RW1_SPEED [rpm]``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import polars as pl
import pyarrow as pa

from flight_bundle.downlink import codec
from pipeline.downlink.bodies import Bulk
from schemas.packet import FieldSpec, PacketLayout, StreamLayout


def _column(
    spec: FieldSpec, ints: np.ndarray, null: np.ndarray, special: tuple, inplace: bool = False,
) -> pl.Series:
    """One decoded column; ``inplace``: a float column's values are written over ``ints``."""
    name = column_name(spec)
    if spec.kind == "enum":  # code -> text by one gather; a bad or missing code gathers None
        k = len(spec.choices)
        ok = (ints >= 0) & (ints < k) & ~null
        lut = pl.Series(name, [*spec.choices, None], dtype=pl.String)
        return lut.gather(pl.Series(np.where(ok, ints, k).astype(np.uint32)))
    if spec.kind == "int":
        return _with_nulls(name, ints, null)
    if inplace:  # the float values overwrite the integers they come from (no new column)
        values = ints.view(np.float64)
        np.multiply(ints, spec.step, out=values)  # numpy copies the overlapping input
    else:
        values = ints * spec.step
    rows, vals = special
    if len(rows):
        values[rows] = vals
    return _with_nulls(name, values, null)


def _with_nulls(name: str, values: np.ndarray, null: np.ndarray) -> pl.Series:
    """A numeric column over ``values``' own memory (no copy), null where ``null``: an Arrow
    array with a validity bitmap (scattering nulls into a polars column copies it)."""
    if not null.any():
        return pl.Series(name, values)
    values = np.ascontiguousarray(values)
    valid = pa.py_buffer(np.packbits(~null, bitorder="little"))
    arrow = pa.Array.from_buffers(pa.from_numpy_dtype(values.dtype), len(values),
                                  [valid, pa.py_buffer(values)])
    return pl.from_arrow(arrow).alias(name)


def column_name(spec: FieldSpec) -> str:
    """Column name with its unit: ``tlm.RW1_SPEED [rpm]``, ``time [s]``; keys stay bare."""
    if spec.name == "time_s":
        return "time [s]"
    if spec.kind in ("enum", "int"):
        return spec.name
    return f"{spec.name} [{spec.unit}]"


@dataclass
class Rows:
    """One stream's decoded rows (numpy), deduplicated on ``cycle``."""

    stream: StreamLayout
    ints: np.ndarray
    null: np.ndarray
    special: list[tuple[np.ndarray, np.ndarray]]  # per column: rows, values (NaN, inf, raw)
    problems: dict[int, list[str]]
    ks: np.ndarray
    cycles: np.ndarray


_SPECIAL_VALUE = np.array([np.nan, np.nan, np.inf, -np.inf, np.nan])


def stream_rows(stream: StreamLayout, bulk: Bulk) -> Rows:
    cols = len(stream.fields)
    ints = bulk.ints
    pk = np.repeat(np.arange(len(bulk.n)), bulk.n)
    starts = np.concatenate(([0], np.cumsum(bulk.n)[:-1]))
    null = np.zeros(ints.shape, bool, order="F")  # like ints: each column contiguous
    j, r, c, code, v = bulk.specials
    row = starts[j] + r
    miss = code == codec.MISSING
    null[row[miss], c[miss]] = True
    rows_s, cols_s, code = row[~miss], c[~miss], code[~miss]
    vals_s = np.where(code == codec.RAW, v[~miss], _SPECIAL_VALUE[code])
    problems: dict[int, list[str]] = {}
    for j, items in bulk.strings:
        for item in items:
            if isinstance(item, list) and len(item) == 2 and isinstance(item[0], int):
                r, texts = item
                if 0 <= r < bulk.n[j] and isinstance(texts, list):
                    problems[int(starts[j]) + r] = [str(t) for t in texts]
    cycles = ints[:, 0]
    keep = np.arange(len(cycles))
    if len(cycles) > 1 and not (cycles[1:] > cycles[:-1]).all():
        _, first = np.unique(cycles, return_index=True)
        keep = np.sort(first)
    if len(keep) < len(cycles):  # duplicates of a cycle (a re-sent window): keep the first
        remap = np.full(len(cycles), -1)
        remap[keep] = np.arange(len(keep))
        ints, null, pk = ints[keep], null[keep], pk[keep]
        live = remap[rows_s] >= 0
        rows_s, cols_s, vals_s = remap[rows_s[live]], cols_s[live], vals_s[live]
        problems = {int(remap[r]): t for r, t in problems.items() if remap[r] >= 0}
        cycles = cycles[keep]
    special = [(rows_s[cols_s == c], vals_s[cols_s == c]) for c in range(cols)]
    return Rows(stream, ints, null, special, problems, bulk.k[pk], cycles)


def restore_observation(layout: PacketLayout, rows: list[Rows]) -> int:
    """Add the re-derived observation back to residual rows; returns rows left unrecoverable.

    A row sent as a residual (``obs.basis`` 1) whose telemetry did not arrive cannot be
    restored: its observation becomes null, and the count is reported.
    """
    from flight_bundle.downlink.derive import Deriver

    targets = [r for r in rows if any(f.residual for f in r.stream.fields)]
    if not targets or layout.translator is None or layout.observation is None:
        return 0
    names, tlm_parts = [], []
    for r in rows:
        cols = [i for i, f in enumerate(r.stream.fields) if f.key.startswith("telemetry/")]
        if cols:
            names += [r.stream.fields[i].key.partition("/")[2] for i in cols]
            tlm_parts.append((r, np.array(cols)))
    deriver = Deriver(layout.translator, layout.observation, names)
    index = {n: i for i, n in enumerate(layout.observation.names)}
    lost = 0
    for t in targets:  # column-major throughout: each telemetry column is one contiguous row
        tlm = np.empty((len(names), len(t.cycles)))
        j = 0
        for r, cols in tlm_parts:
            steps = np.array([r.stream.fields[c].step for c in cols])
            same = np.array_equal(r.cycles, t.cycles)
            block = r.ints.T[_span(cols)]
            vals = tlm[j : j + len(cols)] if same else np.empty((len(cols), len(r.cycles)))
            np.multiply(block, steps[:, None], out=vals)
            null = r.null.T[_span(cols)]
            bad = [k for k, c in enumerate(cols) if len(r.special[c][0])]
            if bad or null.any():
                vals[null] = np.nan
                for k in bad:
                    vals[k, r.special[cols[k]][0]] = np.nan
            if not same:  # line the rows up on cycle
                order = np.argsort(r.cycles, kind="stable")
                dst = tlm[j : j + len(cols)]
                if len(order):
                    pos = np.clip(np.searchsorted(r.cycles[order], t.cycles), 0, len(order) - 1)
                    found = r.cycles[order[pos]] == t.cycles
                    dst[:] = vals[:, order[pos]]
                    dst[:, ~found] = np.nan
                else:
                    dst[:] = np.nan
            j += len(cols)
        derived = deriver.derive_columns(tlm, overwrite=True)
        rc = np.array([i for i, f in enumerate(t.stream.fields) if f.residual])
        bc = [i for i, f in enumerate(t.stream.fields) if f.key == "basis"][0]
        comps = [index[t.stream.fields[c].key.partition("/")[2]] for c in rc]
        steps = np.array([t.stream.fields[c].step for c in rc])
        basis = (t.ints[:, bc] == 1) & ~t.null[:, bc]
        by_column, rs = t.ints.T, _span(rc)
        with np.errstate(invalid="ignore", over="ignore"):
            scaled = derived[_span(comps)] / steps[:, None]
            good = np.abs(scaled) < 2.0**60  # False for NaN too
        if good.all() and basis.all():  # every row a residual, every derivation finite
            by_column[rs] += np.rint(scaled, out=scaled).astype(np.int64)
            continue
        qder = np.rint(np.where(good, scaled, 0.0)).astype(np.int64)
        by_column[rs] = np.where(basis, by_column[rs] + qder, by_column[rs])
        unrecoverable = basis & ~good
        t.null.T[rs] |= unrecoverable
        lost += int(unrecoverable.any(axis=0).sum())
    return lost


def _span(idx) -> slice | np.ndarray:
    """``idx`` as a slice when it is a run of consecutive indices (a view, not a copy)."""
    idx = np.asarray(idx, dtype=np.int64)
    if len(idx) and np.array_equal(idx, np.arange(idx[0], idx[0] + len(idx))):
        return slice(int(idx[0]), int(idx[0]) + len(idx))
    return idx


def rows_frame(r: Rows, layout_id: int, run: int = 0) -> pl.DataFrame:
    stream = r.stream
    series = [_column(f, r.ints[:, c], r.null[:, c], r.special[c], inplace=True)
              for c, f in enumerate(stream.fields)]  # r.ints is not read after its frame
    if "time [s]" in [s.name for s in series]:
        counts = np.zeros(len(r.ints) + 1, np.int32)
        for row, texts in r.problems.items():
            counts[row + 1] = len(texts)
        texts = [t.encode() for row in sorted(r.problems) for t in r.problems[row]]
        lists = pa.ListArray.from_arrays(_arrow_int32(np.cumsum(counts, dtype=np.int32)), _arrow_strings(texts))
        series.append(pl.from_arrow(lists).alias("problems"))
    series.append(pl.Series(f"thin_k.t{stream.tier}", r.ks, dtype=pl.Int32))
    if stream.tier == 0:
        series.append(pl.Series("layout_id", np.full(len(r.ints), layout_id, np.int64)))
    series.append(pl.Series("run", np.full(len(r.ints), run, np.int64)))
    return pl.DataFrame(series)


# Arrow arrays built from their buffers: ``pa.array`` imports pandas (slow to import) to check
# whether its input is a pandas object.
def _arrow_int32(values: np.ndarray) -> pa.Array:
    values = np.ascontiguousarray(values, np.int32)
    return pa.Array.from_buffers(pa.int32(), len(values), [None, pa.py_buffer(values)])


def _arrow_strings(encoded: list[bytes]) -> pa.Array:
    """UTF-8 ``encoded`` texts as an Arrow string array."""
    offsets = np.zeros(len(encoded) + 1, np.int32)
    np.cumsum([len(b) for b in encoded], out=offsets[1:])
    return pa.Array.from_buffers(pa.string(), len(encoded),
                                 [None, pa.py_buffer(offsets), pa.py_buffer(b"".join(encoded))])
