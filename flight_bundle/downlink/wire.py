"""The downlink wire format: CCSDS Space Packets with a time secondary header and a CRC.

One packet, big-endian throughout::

    primary header     6 B   CCSDS 133.0-B (spacepackets): version 0, TM, secondary header
                             flag set, APID, sequence flags, 14-bit sequence count, length
    secondary header  15 B   CUC time of the first record (u32 s + u16 1/65536 s),
                             schema version (u8), layout id (u32, CRC-32 of the layout JSON),
                             run id (u32, drawn when the outbox starts, kept across restarts)
    user data          n B   stream-specific (see below)
    CRC                2 B   CRC-16/CCITT-FALSE (ECSS-E-70-41) over everything before it

User data of a decision-tier packet: ``u8 flags`` (zero), ``u16 thin_k`` (every k-th record of the window is
kept), ``u32 window_first_cycle``, ``u16 window_records``, then a zstd frame (no checksum or
dictionary id: :func:`tier_compression`) holding the column body (:func:`encode_body`).
Events: ``u8 flags`` then a zstd frame of JSON lines. Meta: a segment of one zstd frame holding
``u32`` length and the layout JSON, split over packets with the CCSDS sequence flags (first /
continuation / last).

The column body inside a tier's zstd frame is :mod:`flight_bundle.downlink.codec`'s.
"""

from __future__ import annotations

import binascii
import math
import struct

import numpy as np
import zstandard
from spacepackets.ccsds.spacepacket import SequenceFlags, SpacePacketHeader

from schemas.packet import SCHEMA_VERSION

PRIMARY_LEN = 6
SECONDARY = struct.Struct(">IHBII")
SECONDARY_LEN = SECONDARY.size
CRC_LEN = 2
OVERHEAD = PRIMARY_LEN + SECONDARY_LEN + CRC_LEN
TIER_HEADER = struct.Struct(">BHIH")
SEQ_MODULO = 1 << 14
#: Both headers' fields (big-endian) as a numpy record, to read every packet's at once: the
#: primary header's three words, then the secondary header's.
HEADER_FIELDS = np.dtype([("id", ">u2"), ("sequence", ">u2"), ("data_length", ">u2"), ("coarse", ">u4"),
                          ("fine", ">u2"), ("version", "u1"), ("layout_id", ">u4"), ("run_id", ">u4")])
#: In the primary header: the packet identification word's APID bits and secondary header
#: flag, the sequence word's count bits and where its sequence flags start.
APID_MASK, SECONDARY_HEADER_FLAG = 0x7FF, 0x800
SEQ_COUNT_MASK, SEQ_FLAGS_SHIFT = SEQ_MODULO - 1, 14
#: A packet's length is its data length field plus this (the primary header and CCSDS's minus one).
LENGTH_BEYOND_FIELD = PRIMARY_LEN + 1
#: CUC fine time units per second.
FINE_PER_S = 65536.0
#: Tier header fields (big-endian) as a numpy record (:data:`TIER_HEADER`).
TIER_HEADER_FIELDS = np.dtype([("flags", "u1"), ("thin_k", ">u2"), ("window_first_cycle", ">u4"),
                               ("window_records", ">u2")])


def crc16(data: bytes | bytearray | memoryview) -> int:
    """CRC-16/CCITT-FALSE (poly 0x1021, init 0xFFFF), the ECSS packet error control."""
    return binascii.crc_hqx(data, 0xFFFF)


def cuc_time(time_s: float) -> tuple[int, int]:
    """Seconds as CUC coarse (u32) and fine (u16, 1/65536 s) fields, clamped to range."""
    if not math.isfinite(time_s) or time_s < 0:
        return 0, 0
    coarse = min(int(time_s), 0xFFFFFFFF)
    fine = min(int((time_s - coarse) * FINE_PER_S), 0xFFFF) if coarse < 0xFFFFFFFF else 0
    return coarse, fine


def cuc_seconds(time_s: float) -> float:
    """The time the secondary header carries for ``time_s``, as the ground reads it back."""
    coarse, fine = cuc_time(time_s)
    return coarse + fine / FINE_PER_S


def tier_compression(level: int) -> zstandard.ZstdCompressionParameters:
    """zstd settings of a decision-tier body: a standard frame without checksum or dictionary
    id, with its content size (the decoder bounds its output by it)."""
    return zstandard.ZstdCompressionParameters.from_level(
        level, write_checksum=0, write_dict_id=0, write_content_size=1)


def tier_decompressor() -> zstandard.ZstdDecompressor:
    """A decompressor of decision-tier frames (:func:`tier_compression`)."""
    return zstandard.ZstdDecompressor()


def frame(
    apid: int,
    seq_count: int,
    time_s: float,
    layout_id: int,
    user_data: bytes,
    seq_flags: SequenceFlags = SequenceFlags.UNSEGMENTED,
    schema_version: int = SCHEMA_VERSION,
    run_id: int = 0,
) -> bytes:
    """One complete Space Packet: headers, user data and CRC."""
    coarse, fine = cuc_time(time_s)
    secondary = SECONDARY.pack(coarse, fine, schema_version, layout_id & 0xFFFFFFFF, run_id & 0xFFFFFFFF)
    header = SpacePacketHeader.tm(
        apid=apid,
        seq_count=seq_count % SEQ_MODULO,
        data_len=SECONDARY_LEN + len(user_data) + CRC_LEN - 1,
        sec_header_flag=True,
        seq_flags=seq_flags,
    )
    body = header.pack() + secondary + user_data
    return bytes(body) + crc16(body).to_bytes(2, "big")
