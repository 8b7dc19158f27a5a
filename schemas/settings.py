"""Stage settings that every mission file may tune: twin, bundle, downlink.

Each stage receives only its own sub-model. Defaults are sensible for a 3U CubeSat on a
2-core machine; a mission file overrides what it needs. The ``train:`` and ``validate:``
sections live in :mod:`schemas.train_settings` and :mod:`schemas.validate_settings`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Literal

from pydantic import Field, field_validator

from schemas.packet import PacketConfig
from schemas.quantity import Q
from schemas.specs import Frozen


class TwinSettings(Frozen):
    """How the digital twin is simulated.

    Attributes:
        engine: ``native`` (fast numpy twin) or ``basilisk`` (optional extra).
        fidelity: ``fast`` (default: reduced-order attitude, slew at rate then hold) or
            ``high`` (MRP feedback control integrated at ``high_fidelity_step``).
        integrator_step: [s] Substep of the fast fidelity's attitude, momentum and power loop.
        eclipse_step: [s] Sampling step of the shadow for power and eclipse timing.
        high_fidelity_step: [s] RK4 step of the high fidelity's attitude loop.
        random_start: Start episodes shorter than ``episode.duration`` at a random time within
            it (so training episodes see every season).
    """

    engine: Literal["native", "basilisk"] = "native"
    fidelity: Literal["fast", "high"] = "fast"
    integrator_step: Q("time", positive=True) = 60.0  # type: ignore[valid-type]
    eclipse_step: Q("time", positive=True) = 10.0  # type: ignore[valid-type]
    high_fidelity_step: Q("time", positive=True) = 1.0  # type: ignore[valid-type]
    random_start: bool = True


class BundleSettings(Frozen):
    """Flight bundle packaging.

    Attributes:
        archive: Also write a single-file archive of the bundle directory.
        hooks_enabled: Allow signed script-hook updates on orbit.
        health_every_cycles: The onboard serve loop writes a health line every N cycles.
        parity_samples: Observations sampled for the numpy-vs-torch parity check.
        parity_tolerance: Largest allowed difference of any action probability.
    """

    archive: bool = True
    hooks_enabled: bool = False
    health_every_cycles: int = Field(default=100, gt=0)
    parity_samples: int = Field(default=10_000, gt=0)
    parity_tolerance: float = Field(default=1e-5, gt=0)


class DownlinkSettings(Frozen):
    """Downlink packets: sizes, budget, field tiers and the precision of every field.

    Attributes:
        max_packet_bytes: Largest packet (one outbox file), headers and CRC included.
        byte_budget_per_pass: Bytes the radio can send per ground pass.
        pass_interval: [s] Record time between passes (the budget's window).
        apid_base: First APID of the bundle's streams (tiers, then +0x10 events, +0x1F meta).
        zstd_level: zstd compression level.
        prefix_codes: Send the noisy columns with prefix codes trained by the bundle stage
            on a twin rollout (false: plain byte planes and zstd, and no codes trained).
        train_time: [s] Twin time the bundle stage flies the bundle for to train the codes
            (they need weeks to see the classes a column takes).
        time_precision: [s] Quantisation step of the record time.
        probability_precision: Quantisation step of the action probabilities.
        observation_precision: Quantisation step of the normalised observation.
        telemetry_precision: Per quantity (``voltage``, ``angle``...), a step with its unit,
            e.g. ``{voltage: "1 mV"}``; unlisted quantities keep the defaults.
        column_precision: Per telemetry column, a step with a unit, e.g.
            ``{EPS_BATT_V: "0.5 mV"}``; overrides ``telemetry_precision``.
        tiers: Tier of each field group: ``decision`` (must be 0), ``observation``,
            ``telemetry``. Lower tiers (larger numbers) are thinned first.
        field_tiers: Per field (``tlm.EPS_BATT_V``), a tier overriding its group's.
    """

    max_packet_bytes: int = Field(default=1024, ge=256, le=65542)
    byte_budget_per_pass: int = Field(default=200_000, gt=0)
    pass_interval: Q("time", positive=True) = 6 * 3600.0  # type: ignore[valid-type]
    apid_base: int = Field(default=0x100, ge=0, le=0x7E0)
    zstd_level: int = Field(default=3, ge=1, le=22)
    prefix_codes: bool = True
    train_time: Q("time", positive=True) = 56 * 86400.0  # type: ignore[valid-type]
    time_precision: Q("time", positive=True) = 1e-3  # type: ignore[valid-type]
    probability_precision: float = Field(default=1e-4, gt=0)
    observation_precision: float = Field(default=1e-4, gt=0)
    telemetry_precision: dict[str, str | float] = {}
    column_precision: dict[str, str | float] = {}
    tiers: dict[Literal["decision", "observation", "telemetry"], int] = {
        "decision": 0,
        "observation": 1,
        "telemetry": 2,
    }
    field_tiers: dict[str, int] = {}

    @field_validator("telemetry_precision")
    @classmethod
    def _quantities(cls, v: dict[str, str | float]) -> dict[str, str | float]:
        from schemas.quantity import DIMENSIONS, parse_difference

        for quantity, step in v.items():
            if quantity not in DIMENSIONS:
                raise ValueError(f"unknown quantity {quantity!r}; known: {', '.join(DIMENSIONS)}")
            if parse_difference(step, quantity) <= 0:
                raise ValueError(f"{quantity}: the step must be positive, got {step!r}")
        return v

    def packet_config(self, columns: Mapping[str, tuple[str, str]] | None = None) -> PacketConfig:
        """The unit-free settings the onboard encoder reads.

        Args:
            columns: Telemetry column -> (quantity, unit), to resolve ``column_precision``
                into each column's own unit.

        Raises:
            UnitError: a precision has the wrong dimension or no unit.
            ConfigError: ``column_precision`` names an unknown column.
        """
        from schemas.errors import ConfigError, Problem
        from schemas.packet import DEFAULT_TELEMETRY_STEP_SI
        from schemas.quantity import parse_difference, unit_factor

        steps = dict(DEFAULT_TELEMETRY_STEP_SI)
        steps.update({q: parse_difference(s, q) for q, s in self.telemetry_precision.items()})
        column_step: dict[str, float] = {}
        columns = columns or {}
        for column, step in self.column_precision.items():
            if column not in columns:
                raise ConfigError(
                    [Problem("mission", f"downlink.column_precision.{column}",
                             f"no telemetry column {column!r}; have {sorted(columns)}")]
                )
            quantity, unit = columns[column]
            column_step[column] = parse_difference(step, quantity) / unit_factor(unit, quantity)
        return PacketConfig(
            max_packet_bytes=self.max_packet_bytes,
            byte_budget_per_pass=self.byte_budget_per_pass,
            pass_interval_s=self.pass_interval,
            apid_base=self.apid_base,
            zstd_level=self.zstd_level,
            prefix_codes=self.prefix_codes,
            time_step_s=self.time_precision,
            probability_step=self.probability_precision,
            observation_step=self.observation_precision,
            telemetry_step_si=steps,
            column_step=column_step,
            tiers=dict(self.tiers),
            field_tiers=dict(self.field_tiers),
        )
