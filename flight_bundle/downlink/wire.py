"""The downlink wire format: CCSDS Space Packets with a time secondary header and a CRC.

One packet, big-endian throughout::

    primary header     6 B   CCSDS 133.0-B (spacepackets): version 0, TM, secondary header
                             flag set, APID, sequence flags, 14-bit sequence count, length
    secondary header  11 B   CUC time of the first record (u32 s + u16 1/65536 s),
                             schema version (u8), layout id (u32, CRC-32 of the layout JSON)
    user data          n B   stream-specific (see below)
    CRC                2 B   CRC-16/CCITT-FALSE (ECSS-E-70-41) over everything before it

User data of a decision-tier packet: ``u8 flags`` (bit 0: zstd dictionary used), ``u16 thin_k``
(every k-th record of the window is kept), ``u32 window_first_cycle``, ``u16 window_records``,
then a zstd frame holding the column body (:func:`encode_body`). Events: ``u8 flags`` then a zstd
frame of JSON lines. Meta: a segment of one zstd frame holding the layout JSON and dictionary,
split over packets with the CCSDS sequence flags (first / continuation / last).

Column body (before zstd, schema version 2): ``u16 n, u16 n_cols, u8 flags`` (bit 0 specials,
bit 1 strings); one code byte per column (bits 0-1 the predictor: 0 offset from the first value,
1 previous value, 2 straight line through the two previous, 3 sinusoid ``rint(c q[i-1]) - q[i-2]``
for orbit-like series; bits 2-4 the residual width 0/1/2/4/8 bytes); an f64 ``c`` per sinusoid
column; the first ``min(2, n)`` rows whole (zigzag u64, byte-shuffled); the residuals of rows
``2..n-1`` (zigzag, so small magnitudes have zero high bytes), grouped by width, each group laid
out byte plane, then column, then row; then the specials (``u16 count``, each ``u16 row, u16
col, u8 code`` and for code 4 an f64), then the strings (``u32 length`` + UTF-8 JSON
``[[row, [text, ...]], ...]``). The predictor of each column is chosen per packet as the one
with the smallest residuals, so smooth series cost next to nothing after zstd.
"""

from __future__ import annotations

import binascii
import json
import math
import struct

import numpy as np
from spacepackets.ccsds.spacepacket import SequenceFlags, SpacePacketHeader

from schemas.packet import SCHEMA_VERSION

PRIMARY_LEN = 6
SECONDARY = struct.Struct(">IHBI")
SECONDARY_LEN = SECONDARY.size
CRC_LEN = 2
OVERHEAD = PRIMARY_LEN + SECONDARY_LEN + CRC_LEN
TIER_HEADER = struct.Struct(">BHIH")
SEQ_MODULO = 1 << 14
FLAG_DICT = 0x01

#: Special value codes in a column body.
MISSING, NAN, POS_INF, NEG_INF, RAW = 0, 1, 2, 3, 4
_LIMIT = 2.0**62  # quantised values beyond this are sent raw (code RAW)
_BODY_HEAD = struct.Struct("<HHB")
#: Per-column predictors: residual against the first value, the previous value, a straight
#: line through the two previous values, or a sinusoid ``c q[i-1] - q[i-2]`` (orbits).
ORDER_OFFSET, ORDER_DELTA, ORDER_DELTA2, ORDER_SINE = 0, 1, 2, 3
HEADS = 2  # values sent whole at the start of every column
WIDTHS = (0, 1, 2, 4, 8)
_WIDTH_CODE = {0: 0, 1: 1, 2: 2, 4: 3, 8: 4}


def crc16(data: bytes | bytearray | memoryview) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF), the ECSS packet error control."""
    return binascii.crc_hqx(data, 0xFFFF)


def cuc_time(time_s: float) -> tuple[int, int]:
    """Seconds as CUC coarse (u32) and fine (u16, 1/65536 s) fields, clamped to range."""
    if not math.isfinite(time_s) or time_s < 0:
        return 0, 0
    coarse = min(int(time_s), 0xFFFFFFFF)
    fine = min(int((time_s - coarse) * 65536.0), 0xFFFF) if coarse < 0xFFFFFFFF else 0
    return coarse, fine


def frame(
    apid: int,
    seq_count: int,
    time_s: float,
    layout_id: int,
    user_data: bytes,
    seq_flags: SequenceFlags = SequenceFlags.UNSEGMENTED,
    schema_version: int = SCHEMA_VERSION,
) -> bytes:
    """One complete Space Packet: headers, user data and CRC."""
    coarse, fine = cuc_time(time_s)
    secondary = SECONDARY.pack(coarse, fine, schema_version, layout_id & 0xFFFFFFFF)
    header = SpacePacketHeader.tm(
        apid=apid,
        seq_count=seq_count % SEQ_MODULO,
        data_len=SECONDARY_LEN + len(user_data) + CRC_LEN - 1,
        sec_header_flag=True,
        seq_flags=seq_flags,
    )
    body = header.pack() + secondary + user_data
    return bytes(body) + crc16(body).to_bytes(2, "big")


def quantise(
    values: np.ndarray, steps: np.ndarray, present: np.ndarray | None
) -> tuple[np.ndarray, list[tuple[int, int, int, float]]]:
    """Float matrix (rows x columns) -> int64 matrix of steps, and the special cells.

    Non-finite, missing (``present`` False) and out-of-range cells become specials; their
    integer slot holds the previous row's value so that deltas stay small.
    """
    scaled = values / steps
    finite = np.isfinite(scaled) & (np.abs(scaled) < _LIMIT)
    if present is not None:
        finite &= present
    specials: list[tuple[int, int, int, float]] = []
    if finite.all():
        return np.rint(scaled).astype(np.int64), specials
    ints = np.rint(np.where(finite, scaled, 0.0)).astype(np.int64)
    for r, c in zip(*np.nonzero(~finite), strict=True):
        v = float(values[r, c])
        if present is not None and not present[r, c]:
            code = MISSING
        elif math.isnan(v):
            code = NAN
        elif v == math.inf:
            code = POS_INF
        elif v == -math.inf:
            code = NEG_INF
        else:
            code = RAW
        specials.append((int(r), int(c), code, v))
        ints[r, c] = ints[r - 1, c] if r > 0 else 0
    return ints, specials


def zigzag(v: np.ndarray) -> np.ndarray:
    """Signed int64 -> unsigned (0, -1, 1, -2 ... -> 0, 1, 2, 3 ...): small magnitudes, small bytes."""
    return ((v << 1) ^ (v >> 63)).view(np.uint64)


def unzigzag(u: np.ndarray) -> np.ndarray:
    u = u.astype(np.uint64, copy=False)
    return (u >> np.uint64(1)).view(np.int64) ^ -(u & np.uint64(1)).view(np.int64)


def sine_coefficients(q: np.ndarray) -> np.ndarray:
    """Per column, least-squares ``c`` of ``q[i] ~ c q[i-1] - q[i-2]`` (a sampled sinusoid has
    ``c = 2 cos(w dt)``), clipped to [-2, 2]."""
    a = q[1:-1].astype(np.float64)
    num = ((q[2:] + q[:-2]).astype(np.float64) * a).sum(axis=0)
    den = (a * a).sum(axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        c = np.where(den > 0, num / den, 2.0)
    return np.clip(np.nan_to_num(c, nan=2.0, posinf=2.0, neginf=-2.0), -2.0, 2.0)


def sine_predict(prev1: np.ndarray, prev2: np.ndarray, c: np.ndarray) -> np.ndarray:
    """The order-3 prediction ``rint(c q[i-1]) - q[i-2]`` (the decoder runs the same).

    Clipped to +-2**62 before the cast: an out-of-range float -> int cast differs between CPUs
    (x86 gives INT64_MIN, ARM saturates), and both ends must predict the same integer.
    """
    guess = np.clip(np.rint(c * prev1.astype(np.float64)), -_LIMIT, _LIMIT)
    return guess.astype(np.int64) - prev2


def _width(peak: int) -> int:
    return 0 if peak == 0 else 1 if peak < 1 << 8 else 2 if peak < 1 << 16 else 4 if peak < 1 << 32 else 8


def encode_body(
    ints: np.ndarray,
    specials: list[tuple[int, int, int, float]],
    strings: list[tuple[int, list[str]]],
) -> bytes:
    """Column body of ``ints`` (rows x columns of int64), see the module docstring."""
    n, cols = ints.shape
    heads = min(HEADS, n)
    flags = (1 if specials else 0) | (2 if strings else 0)
    orders = np.zeros(cols, np.int64)
    coefs = np.full(cols, 2.0)
    resid = np.zeros((0, cols), np.int64)
    with np.errstate(over="ignore", invalid="ignore"):
        if n > heads:
            q = ints
            cands = [q[2:] - q[0], q[2:] - q[1:-1]]
            if n > 3:
                coefs = sine_coefficients(q)
                cands += [q[2:] - 2 * q[1:-1] + q[:-2], q[2:] - sine_predict(q[1:-1], q[:-2], coefs)]
            stack = np.stack(cands)
            cost = np.abs(stack.astype(np.float64)).sum(axis=1)
            orders = np.argmin(cost, axis=0)
            resid = np.take_along_axis(stack, orders[None, None, :], axis=0)[0]
    u = zigzag(np.ascontiguousarray(resid))
    peaks = u.max(axis=0) if len(u) else np.zeros(cols, np.uint64)
    widths = [_width(int(p)) for p in peaks]
    codes = bytes(int(o) | (_WIDTH_CODE[w] << 2) for o, w in zip(orders, widths, strict=True))
    sine = orders == ORDER_SINE
    warr = np.array(widths)
    planes = []
    for w in WIDTHS[1:]:  # columns of one width together: (byte plane, column, row)
        sel = np.flatnonzero(warr == w)
        if len(sel):
            block = np.ascontiguousarray(u[:, sel]).astype(f"<u{w}").view(np.uint8)
            planes.append(block.reshape(len(u), len(sel), w).transpose(2, 1, 0).tobytes())
    head = zigzag(np.ascontiguousarray(ints[:heads]).reshape(-1))
    parts = [
        _BODY_HEAD.pack(n, cols, flags),
        codes,
        coefs[sine].astype("<f8").tobytes(),
        head.astype("<u8").view(np.uint8).reshape(-1, 8).T.tobytes(),
        *planes,
    ]
    if specials:
        out = bytearray(struct.pack("<H", len(specials)))
        for r, c, code, v in specials:
            out += struct.pack("<HHB", r, c, code)
            if code == RAW:
                out += struct.pack("<d", v)
        parts.append(bytes(out))
    if strings:
        text = json.dumps(strings, separators=(",", ":"), ensure_ascii=False).encode()
        parts.append(struct.pack("<I", len(text)) + text)
    return b"".join(parts)
