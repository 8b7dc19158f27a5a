"""Downlink packet layout: which fields go in which stream, with which precision.

Unit-free (SI floats and unit strings only) so the onboard encoder can use it with pydantic
alone. The ground resolves the mission's ``downlink:`` section (values with units) into a
:class:`PacketConfig`; :func:`build_layout` turns that plus the bundle's observation spec,
action spec and telemetry columns into a :class:`PacketLayout`, which both ends share: the
encoder announces it in meta packets and the decoder reads it back from them.

Streams and APIDs (``apid_base`` defaults to 0x100):

====================  ==================  =================================================
APID                  stream              content
====================  ==================  =================================================
``apid_base + t``     decision tier ``t``  column-wise records (tier 0 decision, 1 observation,
                                          2 raw telemetry by default), joined on ``cycle``
``apid_base + 0x10``  events              update accepted/rejected/rolled back, errors, health
``apid_base + 0x1F``  meta                this layout (JSON, with the prefix codes)
====================  ==================  =================================================

Every value field is quantised to its declared ``step`` (in its unit), so decoding is exact to
half a step. The record keys the encoder reads are fixed by the serve loop's decision record:
``time_s, cycle, action, action_index, probs, authority, approval, observation, telemetry,
problems``.
"""

from __future__ import annotations

import json
import zlib
from collections.abc import Sequence
from datetime import datetime
from typing import Literal

from pydantic import Field, model_serializer, model_validator

from schemas.specs import ActionSpec, Frozen, ObservationSpec
from schemas.telemetry import TranslatorConfig, parse_signal, signal_dimension

#: Wire format version written in every packet's secondary header; the decoder reads this one
#: only. Bump it on any change of the wire, with ``docs/downlink.md`` in the same commit.
SCHEMA_VERSION = 12
#: Offsets from ``apid_base`` of the non-tier streams.
EVENTS_OFFSET = 0x10
META_OFFSET = 0x1F
#: The bundle file holding the trained prefix codes (optional, JSON ``{field name: [code
#: length of each class]}``): the bundle's layout carries them to the encoder and, in the meta
#: packets, to the ground.
CODES_FILE = "downlink.codes.json"
#: Classes of a prefix-coded residual (its bit length, 0..64) and the longest codeword [bit].
CODE_CLASSES = 65
CODE_MAX_LEN = 12
#: Enum choices of the decision record's state fields (``None`` is a valid state: "not given").
AUTHORITIES: tuple[str | None, ...] = (None, "recommend", "autonomous")
APPROVALS: tuple[str | None, ...] = (None, "pending", "autonomous", "none")
#: Field groups a tier can be assigned to.
Group = Literal["decision", "observation", "telemetry"]

#: Default quantisation steps of telemetry by quantity [SI unit of the quantity].
DEFAULT_TELEMETRY_STEP_SI: dict[str, float] = {
    "time": 1e-3,  # 1 ms
    "angle": 1.745329251994e-4,  # 0.01 deg
    "angular_velocity": 1.745329251994e-5,  # 0.001 deg/s
    "length": 1.0,  # 1 m
    "velocity": 1e-3,  # 1 mm/s
    "voltage": 1e-3,  # 1 mV
    "current": 1e-3,  # 1 mA
    "energy": 1.0,  # 1 J
    "charge": 0.36,  # 0.1 mA*h
    "temperature": 0.01,  # 0.01 K
    "magnetic_field": 1e-9,  # 1 nT
    "power": 1e-3,  # 1 mW
    "dimensionless": 1e-3,
}


class PacketConfig(Frozen):
    """The downlink settings with every unit resolved to SI (shipped in the bundle).

    Attributes:
        max_packet_bytes: Largest packet (one outbox file), headers and CRC included.
        byte_budget_per_pass: Bytes the radio can send per pass; lower tiers are thinned first.
        pass_interval_s: [s] Record time between passes; the encoder flushes at each boundary.
        apid_base: First APID of this bundle's streams (11-bit APID space).
        zstd_level: zstd compression level of the payloads.
        prefix_codes: Send the columns the bundle ships prefix codes for (:data:`CODES_FILE`)
            coded (false: the bundle stage trains none).
        time_step_s: [s] Quantisation step of ``time_s``.
        probability_step: Quantisation step of the action probabilities.
        observation_step: Quantisation step of the observation, in normalised units (the
            policy's input, i.e. the raw value divided by the component's scale).
        telemetry_step_si: [SI] Quantisation step of telemetry per quantity (``"voltage"``).
        column_step: Per telemetry column, a step in the column's own unit (overrides).
        tiers: Tier of each field group (0 = most important, thinned last).
        field_tiers: Per field (``"tlm.EPS_BATT_V"``, ``"obs.battery_charge_fraction"``), a
            tier overriding its group's.
        observation_residual: Send the observation as its residual against the re-derivation
            from the (quantised) telemetry through the translator, so a consistent observation
            costs next to nothing; a record whose telemetry is thinned away, missing or
            special is sent in full (its ``obs.basis`` is 0).
        epoch_utc: ISO 8601 UTC instant of mission time 0 (the orbit epoch), carried to the
            ground in the layout so its tables give UTC alongside mission time; None: unknown.
    """

    max_packet_bytes: int = Field(default=1024, ge=256, le=65542)
    byte_budget_per_pass: int = Field(default=200_000, gt=0)
    pass_interval_s: float = Field(default=6 * 3600.0, gt=0)
    apid_base: int = Field(default=0x100, ge=0, le=0x7FF - META_OFFSET)
    zstd_level: int = Field(default=3, ge=1, le=22)  # lime: 7 (missions/lime.yaml)
    prefix_codes: bool = True
    time_step_s: float = Field(default=1e-3, gt=0)
    probability_step: float = Field(default=1e-4, gt=0)
    observation_step: float = Field(default=1e-4, gt=0)
    telemetry_step_si: dict[str, float] = Field(
        default_factory=lambda: dict(DEFAULT_TELEMETRY_STEP_SI)
    )
    column_step: dict[str, float] = Field(default_factory=dict)
    tiers: dict[Group, int] = Field(
        default_factory=lambda: {"decision": 0, "observation": 1, "telemetry": 2}
    )
    field_tiers: dict[str, int] = Field(default_factory=dict)
    observation_residual: bool = True
    epoch_utc: str | None = None

    @model_validator(mode="after")
    def _checks(self) -> PacketConfig:
        for name, step in {**self.telemetry_step_si, **self.column_step}.items():
            if not step > 0:
                raise ValueError(f"step of {name!r} must be positive, got {step}")
        for name, tier in {**self.tiers, **self.field_tiers}.items():
            if not 0 <= tier < EVENTS_OFFSET:
                raise ValueError(f"tier of {name!r} must be in 0..{EVENTS_OFFSET - 1}, got {tier}")
        if self.tiers.get("decision", 0) != 0:
            raise ValueError("the decision group must be tier 0 (it is thinned last)")
        _check_epoch(self.epoch_utc)
        return self


FieldKind = Literal["float", "int", "enum"]


class FieldSpec(Frozen):
    """One column of a decision stream.

    Attributes:
        name: Column name without unit (``"tlm.RW1_SPEED"``, ``"obs.sigma_BN[0]"``).
        key: Where the value sits in the decision record: ``"time_s"``, ``"cycle"``,
            ``"action_index"``, ``"authority"``, ``"approval"``, ``"probs/<action>"``,
            ``"observation/<component>"``, ``"telemetry/<column>"``.
        unit: Unit of the value as recorded (``"rpm"``, ``"1"`` for dimensionless).
        step: [unit] Quantisation step; decoding is exact to ``step / 2``.
        kind: ``float`` (quantised), ``int`` (exact) or ``enum`` (index into ``choices``).
        choices: For ``enum``: the values, in code order.
        signal: For telemetry: the translator signal it carries (``"wheel_speed[0]"``).
        residual: ``"observation"`` when the value is sent as its residual against the
            re-derivation from the telemetry (rows whose stream's ``obs.basis`` is 1).
        si_factor: For telemetry: SI value of one ``unit`` (the cross-column predictors work
            in SI: attitude in rad, position in m).
        code: Codeword length [bit] of each of the :data:`CODE_CLASSES` residual classes of a
            prefix code trained for this column (``flight_bundle.downlink.prefix``); empty: the
            column is sent as byte planes only. Left out of the JSON when empty.
    """

    name: str
    key: str
    unit: str
    step: float = Field(gt=0)
    kind: FieldKind = "float"
    choices: tuple[str | None, ...] = ()
    signal: str = ""
    residual: Literal["", "observation"] = ""
    si_factor: float = 1.0
    code: tuple[int, ...] = ()

    @model_validator(mode="after")
    def _code(self) -> FieldSpec:
        if self.code:
            if len(self.code) != CODE_CLASSES or not all(1 <= n <= CODE_MAX_LEN for n in self.code):
                raise ValueError(f"{self.name}: code: expected {CODE_CLASSES} codeword lengths of "
                                 f"1..{CODE_MAX_LEN} bits, got {list(self.code)[:8]}... ({len(self.code)})")
            if sum(2.0**-n for n in self.code) > 1.0:
                raise ValueError(f"{self.name}: code: the lengths are not a prefix code (Kraft sum > 1)")
        return self

    @model_serializer(mode="wrap")
    def _dump(self, handler):
        out = handler(self)
        if not self.code:
            out.pop("code", None)
        return out


class StreamLayout(Frozen):
    """The columns of one decision tier; its packets go out on ``apid``."""

    tier: int
    apid: int
    fields: tuple[FieldSpec, ...]

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.fields)


class PacketLayout(Frozen):
    """Everything both ends must agree on to read a packet's payload.

    Attributes:
        schema_version: Wire format version (:data:`SCHEMA_VERSION`).
        mission: Mission name, for the ground's tables.
        actions: Action names in policy order (``action_index`` codes).
        streams: Decision tiers, tier 0 first; every stream starts with ``cycle``.
        events_apid: APID of the event stream.
        meta_apid: APID of the meta stream.
        translator: The bundle's translator config, when observation fields are residuals
            (the ground re-derives the observation from the decoded telemetry with it).
        observation: The observation spec the translator produces (same condition).
        epoch_utc: ISO 8601 UTC instant of mission time 0 (``time_s`` counts SI seconds from
            it); None when the bundle does not know it (the ground's tables then give mission
            time only).
    """

    schema_version: int = SCHEMA_VERSION
    mission: str = ""
    actions: tuple[str, ...]
    streams: tuple[StreamLayout, ...]
    events_apid: int
    meta_apid: int
    translator: TranslatorConfig | None = None
    observation: ObservationSpec | None = None
    epoch_utc: str | None = None

    @model_validator(mode="after")
    def _epoch(self) -> PacketLayout:
        _check_epoch(self.epoch_utc)
        return self

    @property
    def layout_id(self) -> int:
        """CRC-32 of the canonical JSON: the id every packet carries."""
        return zlib.crc32(self.canonical_json().encode())

    def canonical_json(self) -> str:
        return json.dumps(self.model_dump(mode="json"), sort_keys=True, separators=(",", ":"))

    def stream(self, apid: int) -> StreamLayout | None:
        for s in self.streams:
            if s.apid == apid:
                return s
        return None

    @property
    def apids(self) -> tuple[int, ...]:
        return (*(s.apid for s in self.streams), self.events_apid, self.meta_apid)

    def field(self, name: str) -> FieldSpec:
        for s in self.streams:
            for f in s.fields:
                if f.name == name:
                    return f
        known = [f.name for s in self.streams for f in s.fields]
        raise KeyError(f"no downlink field {name!r}; known: {known}")


def _check_epoch(text: str | None) -> None:
    """An epoch must be an ISO 8601 instant with its UTC offset (never a local time)."""
    if text is None:
        return
    try:
        when = datetime.fromisoformat(text)
    except ValueError as exc:
        raise ValueError(f"epoch_utc {text!r}: not an ISO 8601 time ({exc})") from exc
    if when.utcoffset() is None:
        raise ValueError(f"epoch_utc {text!r}: no UTC offset (write it as 2026-01-01T00:00:00+00:00)")


def _unit_label(unit: str) -> str:
    return unit if unit and unit != "dimensionless" else "1"


def build_layout(
    config: PacketConfig,
    observation: ObservationSpec,
    actions: ActionSpec,
    translator: TranslatorConfig,
    mission: str = "",
    codes: dict[str, Sequence[int]] | None = None,
) -> PacketLayout:
    """Lay out the decision streams from the bundle's specs and the resolved settings.

    ``codes``: per field name, the trained prefix code's lengths (:attr:`FieldSpec.code`).

    Raises:
        ValueError: a ``field_tiers`` or ``column_step`` entry names no field or column.
    """
    fields: list[tuple[str, FieldSpec]] = [
        ("decision", FieldSpec(name="time_s", key="time_s", unit="s", step=config.time_step_s)),
        (
            "decision",
            FieldSpec(
                name="action", key="action_index", unit="1", step=1, kind="enum",
                choices=(None, *actions.names),
            ),
        ),
    ]
    for name in actions.names:
        fields.append(
            ("decision", FieldSpec(name=f"prob.{name}", key=f"probs/{name}", unit="1",
                                   step=config.probability_step))
        )
    fields += [
        ("decision", FieldSpec(name="authority", key="authority", unit="1", step=1,
                               kind="enum", choices=AUTHORITIES)),
        ("decision", FieldSpec(name="approval", key="approval", unit="1", step=1,
                               kind="enum", choices=APPROVALS)),
    ]
    residual = "observation" if config.observation_residual else ""
    for comp in observation.components:
        fields.append(
            ("observation", FieldSpec(name=f"obs.{comp.name}", key=f"observation/{comp.name}",
                                      unit="1", step=config.observation_step, residual=residual))
        )
    columns = {c.column for c in translator.columns}
    unknown = sorted(set(config.column_step) - columns)
    if unknown:
        raise ValueError(f"downlink.column_step: no telemetry column {unknown}; have {sorted(columns)}")
    for col in translator.columns:
        signal, _ = parse_signal(col.signal, translator.n_wheels)
        dimension = col.quantity or signal_dimension(signal)  # housekeeping: its own quantity
        if col.column in config.column_step:
            step = config.column_step[col.column]
        else:
            step_si = config.telemetry_step_si.get(dimension)
            if step_si is None:
                raise ValueError(
                    f"downlink.telemetry_precision: no step for quantity {dimension!r} "
                    f"(column {col.column}); add one like {dimension}: <step with unit>"
                )
            step = step_si / col.si_factor
        fields.append(
            ("telemetry", FieldSpec(name=f"tlm.{col.column}", key=f"telemetry/{col.column}",
                                    unit=_unit_label(col.unit), step=step, signal=col.signal,
                                    si_factor=col.si_factor))
        )
    names = {f.name for _, f in fields}
    unknown = sorted(set(config.field_tiers) - names)
    if unknown:
        raise ValueError(f"downlink.field_tiers: no field {unknown}; have {sorted(names)}")
    if codes:
        unknown = sorted(set(codes) - names)
        if unknown:
            raise ValueError(f"downlink codes: no field {unknown}; have {sorted(names)}")
        fields = [(g, FieldSpec.model_validate({**f.model_dump(), "code": tuple(codes[f.name])})
                   if f.name in codes else f) for g, f in fields]
    by_tier: dict[int, list[FieldSpec]] = {}
    for group, spec in fields:
        tier = config.field_tiers.get(spec.name, config.tiers.get(group, 0))
        by_tier.setdefault(tier, []).append(spec)
    cycle = FieldSpec(name="cycle", key="cycle", unit="1", step=1, kind="int")
    basis = FieldSpec(name="obs.basis", key="basis", unit="1", step=1, kind="int")
    streams = tuple(
        StreamLayout(tier=t, apid=config.apid_base + t, fields=(
            cycle, *by_tier[t], *((basis,) if any(f.residual for f in by_tier[t]) else ())))
        for t in sorted(by_tier)
    )
    return PacketLayout(
        mission=mission,
        actions=actions.names,
        streams=streams,
        events_apid=config.apid_base + EVENTS_OFFSET,
        meta_apid=config.apid_base + META_OFFSET,
        translator=translator.without_spellings() if residual else None,
        observation=observation if residual else None,
        epoch_utc=config.epoch_utc,
    )
