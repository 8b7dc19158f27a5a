"""The ``observation:`` section: the features the agent observes, their units and scales.

:data:`FEATURES` lists what the twin can emit and :data:`FEATURE_SIGNALS` the telemetry each
feature is derived from onboard; the mission's ordered list of :class:`FeatureConfig` becomes
its :class:`~schemas.specs.ObservationSpec`.
"""

from __future__ import annotations

from typing import Any

from pydantic import model_validator
from pydantic_core import PydanticCustomError

from schemas.quantity import DIMENSIONS, parse_quantity
from schemas.specs import Frozen

#: Observation features the twin can emit: name -> (components, dimension, default scale [SI]).
#: A component count of 0 means one per reaction wheel.
FEATURES: dict[str, tuple[int, str, float]] = {
    "BN": (9, "dimensionless", 1.0),
    "sigma_BN": (3, "dimensionless", 1.0),
    "omega_BN_B": (3, "angular_velocity", 0.01),
    "r_BN_N": (3, "length", 7.0e6),
    "v_BN_N": (3, "velocity", 8.0e3),
    "battery_charge_fraction": (1, "dimensionless", 1.0),
    "wheel_speed_fraction": (0, "dimensionless", 1.0),
    "sun_B": (3, "dimensionless", 1.0),
    "eclipse": (1, "dimensionless", 1.0),
    "orbit_phase": (2, "dimensionless", 1.0),
}
#: Telemetry signals a feature is derived from (any one of the alternatives suffices).
FEATURE_SIGNALS: dict[str, tuple[tuple[str, ...], ...]] = {
    "BN": (("attitude_rpy",), ("sigma_BN",)),
    "sigma_BN": (("attitude_rpy",), ("sigma_BN",)),
    "omega_BN_B": (("omega_BN_B",),),
    "r_BN_N": (("r_BN_N",),),
    "v_BN_N": (("v_BN_N",),),
    "battery_charge_fraction": (
        ("battery_voltage", "battery_current", "battery_current_direction"),
        ("battery_charge",),
    ),
    "wheel_speed_fraction": (("wheel_speed",),),
    "sun_B": (("sun_B",),),
    "eclipse": (("eclipse",),),
    "orbit_phase": (("r_BN_N", "v_BN_N"),),
}
UNITS_SI_LABEL = {name: ("" if d.si == "dimensionless" else d.si) for name, d in DIMENSIONS.items()}


class FeatureConfig(Frozen):
    """One observation feature.

    Attributes:
        name: A key of :data:`FEATURES`.
        scale: [SI unit of the feature] Normalisation scale (default per feature).
    """

    name: str
    scale: float

    @model_validator(mode="before")
    @classmethod
    def _parse(cls, data: Any) -> Any:
        if isinstance(data, str):
            data = {"name": data}
        if not isinstance(data, dict):
            return data
        name = data.get("name")
        if name not in FEATURES:
            import difflib

            close = difflib.get_close_matches(str(name), list(FEATURES), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise PydanticCustomError(
                "feature",
                f"unknown observation feature {name!r}{hint}; known: {', '.join(FEATURES)}",
            )
        _, dimension, default = FEATURES[name]
        raw = data.get("scale")
        scale = default if raw is None else parse_quantity(raw, dimension)
        if scale <= 0:
            raise PydanticCustomError("feature", f"scale must be positive, got {raw!r}")
        return {**data, "scale": scale}


DEFAULT_FEATURES = (
    "sigma_BN",
    "omega_BN_B",
    "r_BN_N",
    "v_BN_N",
    "battery_charge_fraction",
    "wheel_speed_fraction",
)


class Observation(Frozen):
    """The observation the agent sees (default: the LIME paper's Table 1, with sigma_BN)."""

    features: tuple[FeatureConfig, ...] = tuple(FeatureConfig(name=n) for n in DEFAULT_FEATURES)
