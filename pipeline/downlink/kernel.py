"""The ground decoder's body kernel compiled with numba: byte planes -> integers in one pass.

:func:`decode_bucket` does for a group of packets with the same row count what the numpy path
in :mod:`pipeline.downlink.decode` (``_planes``, ``unzigzag``, ``_undo_column``) does with whole-array
operations: gather each column's bytes from its width group, undo the zigzag, undo the
column's own predictor (offset, delta, straight line, sinusoid). Cross-column predictors are
left as residuals for the numpy code to add. The numpy path stays the reference and the
fallback when numba is not installed; a test pins the two to the same integers. The sinusoid
step is ``rint(c * q[i-1]) - q[i-2]`` with ``c = k / 2**29`` evaluated in the same order as
:func:`flight_bundle.downlink.predict.sine_predict`, so both give the same integers.

:func:`kernels` imports numba and compiles them on its first call (cached next to this file,
``cache=True``): numba's start-up costs ~0.5 s a process, more than the numpy path needs for
a few months of packets, so the decoder asks for them only for large inputs.

:func:`_prefix_bucket` reads the prefix-coded columns (wire schema 7) before
:func:`_decode_bucket` undoes their predictors; :mod:`pipeline.downlink.prefix_codes` is its numpy
twin.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from flight_bundle.downlink import predict
from schemas.packet import CODE_MAX_LEN

_LIMIT = 2.0**62
_CODE_BITS = CODE_MAX_LEN  # a prefix codeword's longest: the decode tables' window
_SINE_ONE = float(2**29)


def _decode_bucket(buf, heads_off, hw, rw, kind, coef, head_base, skip, n, out):  # pragma: no cover - jitted
    G, cols = hw.shape
    h = min(2, n)
    m = n - h
    for g in range(G):
        if skip[g]:
            continue
        pos = heads_off[g]
        for block in range(2):
            rows = h if block == 0 else m
            first = 0 if block == 0 else h
            widths = hw if block == 0 else rw
            for w in (1, 2, 4, 8):
                cnt = 0
                for c in range(cols):
                    if widths[g, c] == w:
                        cnt += 1
                if cnt == 0:
                    continue
                stride = cnt * rows
                rank = 0
                for c in range(cols):
                    if widths[g, c] != w:
                        continue
                    base = pos + rank * rows
                    dst = out[c, g, first : first + rows]
                    if w == 1:  # the common widths unrolled: loops the compiler vectorises
                        for i in range(rows):
                            u = np.uint64(buf[base + i])
                            dst[i] = np.int64(u >> np.uint64(1)) ^ -np.int64(u & np.uint64(1))
                    elif w == 2:
                        for i in range(rows):
                            u = np.uint64(buf[base + i]) | np.uint64(buf[base + stride + i]) << np.uint64(8)
                            dst[i] = np.int64(u >> np.uint64(1)) ^ -np.int64(u & np.uint64(1))
                    else:
                        for i in range(rows):
                            u = np.uint64(0)
                            for b in range(w):
                                u |= np.uint64(buf[base + b * stride + i]) << np.uint64(8 * b)
                            dst[i] = np.int64(u >> np.uint64(1)) ^ -np.int64(u & np.uint64(1))
                    rank += 1
                pos += w * stride
            if block == 0:
                for c in range(cols):
                    if widths[g, c] == 0:
                        for i in range(rows):
                            out[c, g, i] = 0
            else:
                for c in range(cols):
                    if widths[g, c] == 0:
                        for i in range(rows):
                            out[c, g, h + i] = 0
        for c in range(cols):
            k = kind[g, c]
            col = out[c, g]
            col[0] += head_base[g, c]  # the first value's prediction from the headers (0 if none)
            if k == 0:  # offset from the first value
                q0 = col[0]
                for i in range(1, n):
                    col[i] += q0
            elif k == 1 or (k == 3 and n <= 2):  # delta
                for i in range(1, n):
                    col[i] += col[i - 1]
            elif k == 2:  # straight line: d_i = d_{i-1} + r_i, q_i = q_{i-1} + d_i
                if n > 1:
                    d = col[1]
                    col[1] = col[0] + d
                    for i in range(2, n):
                        d += col[i]
                        col[i] = col[i - 1] + d
            elif k == 3:  # sinusoid: below, many packets' chains at once
                col[1] += col[0]
            # k >= 4: a cross-column residual, completed by _relations
    # The sinusoid recurrence is serial along a column (a chain of float multiply, rint and
    # integer adds); stepping the row outermost runs every packet's chain of a column side by
    # side, so the CPU overlaps them instead of waiting on one.
    sel = np.empty(G, np.int64)
    cfs = np.empty(G)
    for c in range(cols):
        m = 0
        for g in range(G):
            if not skip[g] and kind[g, c] == 3 and n > 2:
                sel[m] = g
                cfs[m] = coef[g, c] / _SINE_ONE
                m += 1
        if m == 0:
            continue
        block = out[c]
        for i in range(2, n):
            for j in range(m):
                g = sel[j]
                guess = np.rint(cfs[j] * float(block[g, i - 1]))
                if guess > _LIMIT:
                    guess = _LIMIT
                elif guess < -_LIMIT:
                    guess = -_LIMIT
                block[g, i] += np.int64(guess) - block[g, i - 2]


def _prefix_bucket(U, start, limit, coded, sym, length, run, zero, sent, skip, h, m, out, end):  # pragma: no cover
    """Prefix-coded rest rows (:mod:`pipeline.downlink.prefix_codes`) of a bucket: residuals into
    ``out[c, g, h:]`` (``cols x G x n`` int64, zigzag undone) of the ``coded`` columns each packet
    ``sent`` coded (``G x cols``; the others came as planes), each stream's end byte into
    ``end`` (-1 past its body's ``limit``). ``U``: the bodies' buffer as the little-endian 64 bits
    at every byte (:func:`pipeline.downlink.prefix_codes.unaligned`): each value is one load, a byte
    swap, its codeword's table entry and its mantissa; a window starting with several class-0
    codewords writes that run of zero residuals at once.

    A packet's chain is serial (each codeword starts where the last one ended: ~7 ns a value
    here, the chain's latency), so two packets' chains, lanes ``a`` and ``b``, are walked side by
    side and the CPU overlaps them: the lane step is written out twice on purpose, its arithmetic
    in the scalar helpers (:func:`_window`, :func:`_value`; numba keeps them in registers, where
    a helper handed the arrays pays reference counting per value: 3-4x slower). Six months of
    lime's chains 14.3 -> 10.5 ms side by side. Measured and not kept: numba's threads over the
    packets (wall ~24 -> ~14 ms, the CPU time up by more); one branch-free step (a run or one
    value, the same code: 12.7 ms in two lanes); one table of the bits a window uses (no
    faster)."""
    last = len(U) - 1  # a damaged stream reads past its body: clamped, it reads zeros
    live = np.flatnonzero(~skip)
    for g in range(len(start)):
        if skip[g]:
            end[g] = start[g]
    for j in range(0, len(live), 2):
        ga = live[j]
        gb = live[j + 1] if j + 1 < len(live) else ga  # an odd one out: lane b stays idle
        pa = start[ga] * 8  # the bit positions
        pb = start[gb] * 8
        for c in coded:
            sc, lc, rc, z = sym[c], length[c], run[c], zero[c]
            da, db = out[c, ga], out[c, gb]
            ia = 0 if sent[ga, c] else m  # a column sent as planes: that lane has nothing here
            ib = 0 if gb != ga and sent[gb, c] else m
            while ia < m or ib < m:
                if ia < m:
                    bits, w = _window(U[min(pa >> 3, last)], pa)
                    r = rc[w]
                    if r > 1:
                        r = min(r, m - ia)
                        da[h + ia : h + ia + r] = 0
                        pa += r * z
                        ia += r
                    else:
                        v, used = _value(bits, np.int64(sc[w]), np.int64(lc[w]))
                        if used == 0:
                            v, used = _long_value(U, last, pa, np.int64(sc[w]), np.int64(lc[w]))
                        da[h + ia] = v
                        pa += used
                        ia += 1
                if ib < m:
                    bits, w = _window(U[min(pb >> 3, last)], pb)
                    r = rc[w]
                    if r > 1:
                        r = min(r, m - ib)
                        db[h + ib : h + ib + r] = 0
                        pb += r * z
                        ib += r
                    else:
                        v, used = _value(bits, np.int64(sc[w]), np.int64(lc[w]))
                        if used == 0:
                            v, used = _long_value(U, last, pb, np.int64(sc[w]), np.int64(lc[w]))
                        db[h + ib] = v
                        pb += used
                        ib += 1
        e = (pb + 7) >> 3
        end[gb] = e if e <= limit[gb] else -1
        e = (pa + 7) >> 3  # after b's: an idle lane b is lane a's packet
        end[ga] = e if e <= limit[ga] else -1


def _window(word, p):  # pragma: no cover - jitted (inlined)
    """``(bits, w)``: the 64-bit ``word`` loaded at byte ``p >> 3`` (little-endian), as the bits from
    bit position ``p`` on (at least 57) and their top ``_CODE_BITS``, the decode tables' index."""
    bits = _bswap(word) << np.uint64(p & 7)
    return bits, np.int64(bits >> np.uint64(64 - _CODE_BITS))


def _value(bits, cls, n):  # pragma: no cover - jitted (inlined)
    """``(residual, bits used)`` of the codeword of class ``cls``, ``n`` bits long, at the top of
    ``bits``, and its mantissa; ``(0, 0)`` when the mantissa runs past ``bits``
    (:func:`_long_value` reads it)."""
    left = cls - 1 if cls > 0 else 0
    if n + left > 57:
        return np.int64(0), np.int64(0)
    mant = ((bits << np.uint64(n)) >> np.uint64(63 - left)) >> np.uint64(1)
    u = (np.uint64(1 if cls > 0 else 0) << np.uint64(left)) | mant
    return np.int64(u >> np.uint64(1)) ^ -np.int64(u & np.uint64(1)), n + left


def _long_value(U, last, p, cls, n):  # pragma: no cover - jitted
    """:func:`_value` of a mantissa longer than one load (over 45 bits), bit by bit."""
    left = cls - 1
    q = p + n
    u = np.uint64(1) << np.uint64(left)
    for k in range(left):
        bit = (_bswap(U[min(q >> 3, last)]) >> np.uint64(63 - (q & 7))) & np.uint64(1)
        u |= bit << np.uint64(left - 1 - k)
        q += 1
    return np.int64(u >> np.uint64(1)) ^ -np.int64(u & np.uint64(1)), n + left


def _bswap(x):  # pragma: no cover - jitted (LLVM makes one instruction of it)
    """The 64-bit ``x`` with its bytes in reverse order."""
    return ((x >> np.uint64(56)) | ((x >> np.uint64(40)) & np.uint64(0xFF00))
            | ((x >> np.uint64(24)) & np.uint64(0xFF0000)) | ((x >> np.uint64(8)) & np.uint64(0xFF000000))
            | ((x << np.uint64(8)) & np.uint64(0xFF00000000)) | ((x << np.uint64(24)) & np.uint64(0xFF0000000000))
            | ((x << np.uint64(40)) & np.uint64(0xFF000000000000)) | (x << np.uint64(56)))


def _relations(out, kind, rk, rt, rs, rn, rsc, params, skip, n, half_c, half_s):  # pragma: no cover
    """Add the cross-column predictions (``rk`` kinds, ``rt`` targets, ``rs`` sources (``rn``
    used), ``rsc`` scales, as :class:`flight_bundle.downlink.predict.Relation`) to the cells
    sent as their residuals, packet by packet, in the relations' order. The same arithmetic,
    in the same order, as ``predict.relation_predict`` and ``predict.sun_predict_from``; the
    attitude's cosines and sines from ``half_c``, ``half_s`` (``3 x G x n``, numpy's, as
    :func:`half_trig` computes them) as ``predict.full_trig`` does."""
    G = kind.shape[0]
    R = len(rk)
    sun = np.zeros((3, n), np.int64)
    for g in range(G):
        if skip[g]:
            continue
        need_sun = False
        for j in range(R):
            if rk[j] == 6 and kind[g, rt[j]] == 6:
                need_sun = True
        if need_sun:
            j = 0
            while rk[j] != 6:
                j += 1
            p = params[g]
            sc = rsc[j]
            step = sc[6]
            for i in range(n):
                rowf = float(i)
                s0 = p[0] / _SUN_S0 + p[3] / _SUN_DS * rowf
                s1 = p[1] / _SUN_S0 + p[4] / _SUN_DS * rowf
                s2 = p[2] / _SUN_S0 + p[5] / _SUN_DS * rowf
                r0 = out[rs[j, 3], g, i] * sc[3]
                r1 = out[rs[j, 4], g, i] * sc[4]
                r2 = out[rs[j, 5], g, i] * sc[5]
                norm = np.sqrt(s0 * s0 + s1 * s1 + s2 * s2)
                if norm == 0:
                    norm = 1.0
                s0, s1, s2 = s0 / norm, s1 / norm, s2 / norm
                along = r0 * s0 + r1 * s1 + r2 * s2
                lit = (along > 0.0) or (r0 * r0 + r1 * r1 + r2 * r2 - along * along > _R2)
                if not lit:  # in the shadow the prediction is zero: no trigonometry
                    sun[0, i] = sun[1, i] = sun[2, i] = 0
                    continue
                c0, c1, c2 = half_c[0, g, i], half_c[1, g, i], half_c[2, g, i]
                h0, h1, h2 = half_s[0, g, i], half_s[1, g, i], half_s[2, g, i]
                cr, sr = c0 * c0 - h0 * h0, (2.0 * h0) * c0
                cp, sp = c1 * c1 - h1 * h1, (2.0 * h1) * c1
                cy, sy = c2 * c2 - h2 * h2, (2.0 * h2) * c2
                u = cy * s0 + sy * s1
                w = cy * s1 - sy * s0
                x = cp * u - sp * s2
                z = sp * u + cp * s2
                sun[0, i] = _to_int(x / step)
                sun[1, i] = _to_int((cr * w + sr * z) / step)
                sun[2, i] = _to_int((cr * z - sr * w) / step)
        for j in range(R):
            t = rt[j]
            if kind[g, t] != rk[j]:
                continue
            col = out[t, g]
            if rk[j] == 4:  # complement: K - sum of the others
                K = np.int64(rsc[j, 0])
                for i in range(n):
                    acc = np.int64(0)
                    for a in range(rn[j]):
                        acc += out[rs[j, a], g, i]
                    col[i] += K - acc
            elif rk[j] == 5:  # argmax of the sources, + 1
                for i in range(n):
                    best = 0
                    top = out[rs[j, 0], g, i]
                    for a in range(1, rn[j]):
                        v = out[rs[j, a], g, i]
                        if v > top:
                            top, best = v, a
                    col[i] += best + 1
            else:  # sun axis
                axis = int(rsc[j, 7])
                for i in range(n):
                    col[i] += sun[axis, i]


def _to_int(x):  # pragma: no cover - jitted
    """``predict._to_int`` of one value: NaN -> 0, rint, clipped to +-2**62."""
    if np.isnan(x):
        return np.int64(0)
    x = np.rint(x)
    if x > _LIMIT:
        x = _LIMIT
    elif x < -_LIMIT:
        x = -_LIMIT
    return np.int64(x)


_SUN_S0, _SUN_DS = 2.0**30, 2.0**36
_R2 = 6378136.6 * 6378136.6


def half_trig(V: np.ndarray, rels) -> tuple[np.ndarray, np.ndarray]:
    """Cosines and sines (``3 x G x n`` each) of the half attitude angles of ``V``
    (``cols x G x n`` integers) for the stream's Sun relations, exactly as
    ``predict.attitude_half_trig`` computes them onboard (empty when there is none)."""
    sun = [r for r in rels if r.kind == 6]
    if not sun:
        return np.zeros((3, 0, 0)), np.zeros((3, 0, 0))
    rel = sun[0]
    with np.errstate(invalid="ignore", over="ignore"):
        return predict.half_trig_of([V[rel.sources[a]] for a in range(3)], rel)


def relation_arrays(rels) -> tuple[np.ndarray, ...]:
    """The relations of a stream as the arrays :func:`relations` takes."""
    R = len(rels)
    rk = np.array([r.kind for r in rels], np.int64)
    rt = np.array([r.target for r in rels], np.int64)
    width = max([len(r.sources) for r in rels] + [1])
    rs = np.zeros((R, width), np.int64)
    rn = np.zeros(R, np.int64)
    rsc = np.zeros((R, max([len(r.scales) for r in rels] + [8])))
    for j, r in enumerate(rels):
        rs[j, : len(r.sources)] = r.sources
        rn[j] = len(r.sources)
        rsc[j, : len(r.scales)] = r.scales
    return rk, rt, rs, rn, rsc


def _restore_add(ints, derived, steps, basis, null, lost):  # pragma: no cover - jitted
    """``ints[c, i] += rint(derived[c, i] / steps[c])`` on residual rows (``basis``); a row
    whose derivation is not finite (or out of range) becomes null in that column and is
    flagged in ``lost``. The same arithmetic as the numpy path of ``_restore_observation``."""
    cols, rows = ints.shape
    for c in range(cols):
        step = steps[c]
        for i in range(rows):
            if not basis[i]:
                continue
            x = derived[c, i] / step
            if abs(x) < _LIMIT_RESTORE:
                ints[c, i] += np.int64(np.rint(x))
            else:
                null[c, i] = True
                lost[i] = True


_LIMIT_RESTORE = 2.0**60


def _crc_tables() -> np.ndarray:
    """Slice-by-8 tables of CRC-16/CCITT-FALSE (poly 0x1021, MSB first): ``T[k][x]`` is the
    CRC (zero init) of byte ``x`` followed by ``k`` zero bytes."""
    t = np.zeros((8, 256), np.uint16)
    for x in range(256):
        c = x << 8
        for _ in range(8):
            c = ((c << 1) ^ 0x1021) if c & 0x8000 else c << 1
        t[0, x] = c & 0xFFFF
    for k in range(1, 8):
        prev = t[k - 1].astype(np.int64)
        t[k] = ((prev << 8) & 0xFFFF) ^ t[0][prev >> 8]
    return t


_CRC_T = _crc_tables()


def _crc16_many(buf, starts, ends, table, out):  # pragma: no cover - jitted
    """CRC-16/CCITT-FALSE (init 0xFFFF) of ``buf[starts[j]:ends[j]]`` for every j, eight bytes
    per step (slice-by-8), the same value as ``binascii.crc_hqx(data, 0xFFFF)``."""
    t0, t1, t2, t3, t4, t5, t6, t7 = (table[0], table[1], table[2], table[3], table[4], table[5],
                                      table[6], table[7])
    for j in range(len(starts)):
        crc = np.uint32(0xFFFF)
        i = starts[j]
        end = ends[j]
        while i + 8 <= end:
            crc = (np.uint32(t7[(crc >> np.uint32(8)) ^ np.uint32(buf[i])])
                   ^ np.uint32(t6[(crc & np.uint32(0xFF)) ^ np.uint32(buf[i + 1])])
                   ^ np.uint32(t5[buf[i + 2]]) ^ np.uint32(t4[buf[i + 3]])
                   ^ np.uint32(t3[buf[i + 4]]) ^ np.uint32(t2[buf[i + 5]])
                   ^ np.uint32(t1[buf[i + 6]]) ^ np.uint32(t0[buf[i + 7]]))
            i += 8
        while i < end:
            crc = ((crc << np.uint32(8)) & np.uint32(0xFFFF)) ^ np.uint32(
                t0[(crc >> np.uint32(8)) ^ np.uint32(buf[i])])
            i += 1
        out[j] = crc


def _scale_inplace(ints, values, step):  # pragma: no cover - jitted
    """``values[i] = ints[i] * step`` where ``values`` is ``ints``'s memory seen as float64:
    each cell is read before it is written, so no copy of the integers is needed (numpy
    makes one when a ufunc's output overlaps its input)."""
    for i in range(len(ints)):
        values[i] = ints[i] * step


@dataclass(frozen=True)
class Kernels:
    """The compiled kernels (:func:`kernels`)."""

    decode_bucket: Callable
    prefix_bucket: Callable
    relations: Callable
    restore_add: Callable
    scale_inplace: Callable
    crc16: Callable

    def crc16_many(self, buf: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
        """CRC-16/CCITT-FALSE of ``buf[starts[j]:ends[j]]`` for every j (:func:`_crc16_many`)."""
        out = np.empty(len(starts), np.uint32)
        self.crc16(buf, starts.astype(np.int64), ends.astype(np.int64), _CRC_T, out)
        return out


_LOADED: list[Kernels | None] = []  # empty until the first kernels() call


def kernels() -> Kernels | None:
    """The compiled kernels, None without numba; numba is imported and they are compiled (or
    read from the cache) on the first call."""
    if not _LOADED:
        try:
            import numba
        except ImportError:  # pragma: no cover - the numpy path runs without it
            _LOADED.append(None)
            return None
        global _to_int, _bswap, _window, _value, _long_value  # compiled first, called from the kernels
        inline = numba.njit(cache=True, nogil=True, inline="always")
        _to_int, _bswap, _window, _value = inline(_to_int), inline(_bswap), inline(_window), inline(_value)
        jit = numba.njit(cache=True, nogil=True)
        _long_value = jit(_long_value)
        _LOADED.append(Kernels(jit(_decode_bucket), jit(_prefix_bucket), jit(_relations), jit(_restore_add),
                               jit(_scale_inplace), jit(_crc16_many)))
    return _LOADED[0]


def loaded() -> bool:
    """True once this process has the compiled kernels (their start-up is paid)."""
    return bool(_LOADED) and _LOADED[0] is not None
