"""The meta stream: the layouts a bundle's encoder announces, read back by the ground.

A meta packet is a segment (CCSDS sequence flags first / continuation / last, or unsegmented)
of one zstd frame holding ``u32`` length, then the layout JSON
(:meth:`schemas.packet.PacketLayout.canonical_json`); its secondary header names the layout's
id (the CRC-32 of that JSON) and it travels on the layout's meta APID.
"""

from __future__ import annotations

import functools
import struct
from pathlib import Path

import numpy as np
import zstandard
from spacepackets.ccsds.spacepacket import SequenceFlags

from flight_bundle.downlink import wire
from pipeline.downlink.packets import Packet, PacketTable
from schemas.errors import PacketError
from schemas.packet import PacketLayout

ZSTD_MAGIC = b"\x28\xb5\x2f\xfd"
#: [B] Largest decompressed meta or body the decoder accepts.
MAX_BODY = 1 << 24
_LENGTH = struct.Struct(">I")


def read_meta(table: PacketTable, rows: np.ndarray) -> dict[int, PacketLayout]:
    """Layouts announced in meta packets among ``rows``, by layout id (segments reassembled
    by seq)."""
    found: dict[int, PacketLayout] = {}
    by_apid: dict[tuple[int, int], list[Packet]] = {}
    # a meta packet is a segment, or unsegmented and starts with the zstd magic (a tier's or
    # the events' user data starts with its flags byte): only those can take part
    ud, ue = table.user_data(rows)
    m = len(ZSTD_MAGIC)
    head = table.arr[np.minimum(ud[:, None] + np.arange(m), max(len(table.arr) - 1, 0))] if len(rows) else \
        np.zeros((0, m), np.uint8)
    magic = (ue - ud >= m) & (head == np.frombuffer(ZSTD_MAGIC, np.uint8)).all(axis=1)
    for j in rows[(table.flags[rows] != SequenceFlags.UNSEGMENTED) | magic].tolist():
        p = table.packet(j)
        by_apid.setdefault((p.apid, p.layout_id), []).append(p)
    for (apid, layout_id), group in by_apid.items():
        if layout_id in found:
            continue
        starts = [p for p in group if p.user_data[:m] == ZSTD_MAGIC and p.seq_flags in (
            SequenceFlags.FIRST_SEGMENT, SequenceFlags.UNSEGMENTED)]
        by_seq = {p.seq: p for p in group}
        for first in starts:
            chunks, seq, p = [first.user_data], first.seq, first
            while p.seq_flags not in (SequenceFlags.LAST_SEGMENT, SequenceFlags.UNSEGMENTED):
                seq = (seq + 1) % wire.SEQ_MODULO
                p = by_seq.get(seq)
                if p is None or p.seq_flags not in (
                    SequenceFlags.CONTINUATION_SEGMENT, SequenceFlags.LAST_SEGMENT):
                    break
                chunks.append(p.user_data)
            else:
                parsed = _parse_meta(b"".join(chunks), apid, layout_id)
                if parsed is not None:
                    found[layout_id] = parsed
                    break
    return found


def _parse_meta(data: bytes, apid: int, layout_id: int) -> PacketLayout | None:
    """The layout a meta segment announces (``u32`` length, then its JSON), None if it is none."""
    try:
        blob = zstandard.ZstdDecompressor().decompress(data, max_output_size=MAX_BODY)
        (n,) = _LENGTH.unpack_from(blob)
        if len(blob) != _LENGTH.size + n:
            return None
        layout = _layout_from_json(blob[_LENGTH.size:])
    except Exception:  # noqa: BLE001 - any failure means "not a meta packet"
        return None
    if layout.layout_id != layout_id or layout.meta_apid != apid:
        return None
    return layout


@functools.lru_cache(maxsize=32)
def _layout_from_json(text: bytes) -> PacketLayout:
    """A layout from its meta packets' JSON, parsed once per text (layouts are frozen): every
    outbox of a bundle announces the same one."""
    return PacketLayout.model_validate_json(text)


def load_layout(path: Path) -> PacketLayout:
    """A layout JSON file (``pipeline downlink decode --layout``).

    Raises:
        PacketError: the file is missing or not a packet layout.
    """
    path = Path(path)
    try:
        layout = PacketLayout.model_validate_json(path.read_bytes())
    except (OSError, ValueError) as exc:
        raise PacketError(f"{path}: not a downlink packet layout ({exc})") from exc
    return layout
