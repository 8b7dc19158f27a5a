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

Column body (before zstd): ``u16 n, u8 width, u8 flags`` (bit 0 specials, bit 1 strings), the
delta bitmask (one bit per column), the base row (``n_cols`` int64, byte-shuffled), the residual
rows ``1..n-1`` (``width``-byte two's complement, byte planes outermost, then columns, then rows),
then the specials (``u16 count``, each ``u16 row, u16 col, u8 code`` and for code 4 an f64), then
the strings (``u32 length`` + UTF-8 JSON ``[[row, [text, ...]], ...]``).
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
_WIDTHS = ((1, np.int8), (2, np.int16), (4, np.int32), (8, np.int64))
_BODY_HEAD = struct.Struct("<HBB")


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


def _shuffle(values: np.ndarray, width: int) -> bytes:
    """Byte planes of ``values`` (any shape, C order) as ``width`` consecutive planes."""
    raw = np.ascontiguousarray(values).astype(f"<i{width}", copy=False).view(np.uint8)
    return raw.reshape(-1, width).T.tobytes()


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


def encode_body(
    ints: np.ndarray,
    specials: list[tuple[int, int, int, float]],
    strings: list[tuple[int, list[str]]],
) -> bytes:
    """Column body of ``ints`` (rows x columns of int64), see the module docstring."""
    n, cols = ints.shape
    base = ints[0]
    diff = np.diff(ints, axis=0)
    offset = ints[1:] - base
    use_delta = np.abs(diff).max(axis=0, initial=0) <= np.abs(offset).max(axis=0, initial=0)
    resid = np.where(use_delta, diff, offset).T  # columns, then rows
    peak = int(np.abs(resid).max(initial=0))
    width = next(w for w, t in _WIDTHS if peak <= np.iinfo(t).max - 1)
    flags = (1 if specials else 0) | (2 if strings else 0)
    parts = [
        _BODY_HEAD.pack(n, width, flags),
        np.packbits(use_delta.astype(np.uint8), bitorder="little").tobytes(),
        _shuffle(base, 8),
        _shuffle(resid, width),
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
