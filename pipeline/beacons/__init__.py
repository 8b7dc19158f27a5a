"""Beacon ingest on the ground: SatNOGS frames -> the mission's telemetry columns.

``pipeline beacons decode MISSION FRAMES --out FILE`` reads received frames
(:mod:`~pipeline.beacons.frames`), decodes them with the SatNOGS community's decoders
(:mod:`~pipeline.beacons.decoder`, the optional AGPL-3.0 extra ``satnogs``, imported only
here), maps the decoder fields to telemetry columns through the mission's
``telemetry.sources.satnogs`` section (:mod:`~pipeline.beacons.ingest`) and writes Parquet, CSV
or JSON lines (:mod:`~pipeline.beacons.write`) that ``pipeline replay`` and
``flight-bundle serve --telemetry`` read. The page: ``docs/beacons.md``.
"""
