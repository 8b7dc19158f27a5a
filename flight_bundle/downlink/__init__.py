"""Onboard downlink: decision and event records -> compact CCSDS Space Packets in the outbox.

API for the serve loop::

    from flight_bundle.downlink import Encoder, sink_for_bundle
    sink = sink_for_bundle(bundle, outbox_dir)      # or Encoder(config, outbox, layout)
    sink.add_decision(record)   # each cycle's decision record (also: sink.decision(record))
    sink.add_event(event)       # {"time_s", "kind", "detail"} (also: sink.event(event))
    sink.flush()                # end of a pass window; called by itself when record time
                                # crosses a pass boundary; close() flushes at shutdown

``sink_for_bundle`` lays the fields out from the bundle's observation spec, action spec and
telemetry columns (:func:`schemas.packet.build_layout`), with the bundle's packet settings
(``downlink.json``) and its trained prefix codes (``downlink.codes.json``) when it ships them;
pass ``config=`` (a :class:`schemas.packet.PacketConfig`, e.g.
``mission.downlink.packet_config(...)``) to override. Sequence counts
persist in the outbox, so a restart continues them. The wire format is in
:mod:`flight_bundle.downlink.wire` (packets) and :mod:`flight_bundle.downlink.codec` (column
bodies); the ground decoder is ``pipeline.downlink.decode``.
"""

from __future__ import annotations

import json
from pathlib import Path

from flight_bundle.bundle import Bundle
from flight_bundle.downlink.encoder import Encoder, WindowReport
from schemas.errors import BundleError
from schemas.packet import CODES_FILE, PacketConfig, PacketLayout, build_layout

__all__ = [
    "Encoder", "WindowReport", "codes_for_bundle", "config_for_bundle", "layout_for_bundle", "sink_for_bundle",
]


def layout_for_bundle(
    bundle: Bundle, config: PacketConfig, codes: dict[str, list[int]] | None = None,
) -> PacketLayout:
    """The packet layout of a loaded :class:`flight_bundle.bundle.Bundle`: with the bundle's
    trained prefix codes (:func:`codes_for_bundle`, or ``codes``) when ``prefix_codes`` is on."""
    if codes is None:
        codes = codes_for_bundle(bundle)
    return build_layout(
        config,
        bundle.observation_spec,
        bundle.action_spec,
        bundle.translator,
        mission=bundle.manifest.mission,
        codes=codes if config.prefix_codes else None,
    )


def codes_for_bundle(bundle: Bundle) -> dict[str, list[int]]:
    """The bundle's trained prefix codes (:data:`schemas.packet.CODES_FILE`), ``{}`` if none.

    Raises:
        BundleError: the file is not a JSON object of field names to code lengths.
    """
    raw = bundle.files.get(CODES_FILE)
    if not raw:
        return {}
    try:
        codes = json.loads(raw)
        if not isinstance(codes, dict) or not all(
                isinstance(v, list) and all(isinstance(n, int) for n in v) for v in codes.values()):
            raise ValueError("expected {field name: [code length, ...]}")
    except ValueError as exc:
        raise BundleError(f"{CODES_FILE}: {exc} (hint: rebuild the bundle with pipeline bundle)") from exc
    return codes


def config_for_bundle(bundle: Bundle) -> PacketConfig:
    """The packet settings the bundle ships (``downlink.json`` ``settings``).

    A bundle built by the bundle stage carries the mission's resolved
    :class:`schemas.packet.PacketConfig` (precisions, tiers, window); a bundle without one
    gets the default precisions with its packet size and byte budget.

    Raises:
        BundleError: ``settings`` is present but is not a packet config.
    """
    d = bundle.downlink
    if d.settings:
        try:
            return PacketConfig.model_validate(d.settings)
        except ValueError as exc:
            raise BundleError(
                f"downlink.json: settings: expected the resolved packet config (SI steps), got "
                f"keys {sorted(d.settings)}: {str(exc)[:300]} (hint: rebuild the bundle with "
                "pipeline bundle, which writes mission.downlink.packet_config)"
            ) from exc
    return PacketConfig(max_packet_bytes=d.max_packet_bytes, byte_budget_per_pass=d.byte_budget_per_pass)


def sink_for_bundle(
    bundle: Bundle,
    outbox: Path,
    config: PacketConfig | None = None,
    fsync: bool = True,
) -> Encoder:
    """An :class:`Encoder` for a loaded bundle, writing to ``outbox``."""
    config = config or config_for_bundle(bundle)
    return Encoder(config, Path(outbox), layout_for_bundle(bundle, config), fsync=fsync)
