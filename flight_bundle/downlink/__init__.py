"""Onboard downlink: decision and event records -> compact CCSDS Space Packets in the outbox.

API for the serve loop::

    from flight_bundle.downlink import Encoder, sink_for_bundle
    sink = sink_for_bundle(bundle, outbox_dir)      # or Encoder(config, outbox, layout)
    sink.add_decision(record)   # each cycle's decision record (also: sink.decision(record))
    sink.add_event(event)       # {"time_s", "kind", "detail"} (also: sink.event(event))
    sink.flush()                # end of a pass window; called by itself when record time
                                # crosses a pass boundary; close() flushes at shutdown

``sink_for_bundle`` lays the fields out from the bundle's observation spec, action spec and
telemetry columns (:func:`schemas.packet.build_layout`), with the bundle's packet size and
byte budget and the default precisions; pass ``config=`` (a
:class:`schemas.packet.PacketConfig`, e.g. ``mission.downlink.packet_config(...)``) and
``dictionary=`` to override. Sequence counts persist in the outbox, so a restart continues them.
The wire format is in :mod:`flight_bundle.downlink.wire`; the ground decoder is
``pipeline.downlink``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import zstandard

from flight_bundle.downlink.encoder import Encoder, WindowReport
from schemas.packet import PacketConfig, PacketLayout, build_layout

__all__ = ["Encoder", "WindowReport", "layout_for_bundle", "open_sink", "sink_for_bundle"]


def dictionary_id(dictionary: bytes | None) -> int:
    """The zstd id of a trained dictionary (0 for none)."""
    return zstandard.ZstdCompressionDict(dictionary).dict_id() if dictionary else 0


def layout_for_bundle(
    bundle: Any, config: PacketConfig, dictionary: bytes | None = None
) -> PacketLayout:
    """The packet layout of a loaded :class:`flight_bundle.bundle.Bundle`."""
    return build_layout(
        config,
        bundle.observation_spec,
        bundle.action_spec,
        bundle.translator,
        mission=bundle.manifest.mission,
        dictionary_id=dictionary_id(dictionary) if config.use_dictionary else 0,
    )


def config_for_bundle(bundle: Any) -> PacketConfig:
    """Default precisions with the bundle's packet size and byte budget."""
    d = getattr(bundle, "downlink", None)
    if d is None:
        return PacketConfig()
    return PacketConfig(max_packet_bytes=d.max_packet_bytes, byte_budget_per_pass=d.byte_budget_per_pass)


def sink_for_bundle(
    bundle: Any,
    outbox: Path,
    config: PacketConfig | None = None,
    dictionary: bytes | None = None,
    fsync: bool = True,
) -> Encoder:
    """An :class:`Encoder` for a loaded bundle, writing to ``outbox``."""
    config = config or config_for_bundle(bundle)
    layout = layout_for_bundle(bundle, config, dictionary)
    return Encoder(config, Path(outbox), layout, dictionary=dictionary, fsync=fsync)


def open_sink(outbox: Path, downlink: Any, bundle: Any = None) -> Any:
    """The serve loop's factory (``flight_bundle.outbox.open_sink``); needs the bundle."""
    if bundle is None:
        from flight_bundle.outbox import JsonLinesSink

        return JsonLinesSink(Path(outbox))
    return sink_for_bundle(bundle, Path(outbox))
