"""Operator features: the observation's components grouped the way an operator reads them.

Integrated gradients attribute to each observation component; summing the components of a
group keeps completeness (the group attributions still add up to the change in probability), so
an operator reads "battery %" rather than ``battery_charge_fraction``. Reaction wheels stay one
group per wheel (an operator desaturates a wheel, not a vector).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from schemas.specs import ObservationSpec

#: Observation feature -> (group key, operator label, what a reading shows).
_GROUPS: dict[str, tuple[str, str]] = {
    "battery_charge_fraction": ("battery", "battery %"),
    "omega_BN_B": ("body_rate", "body rate"),
    "sun_B": ("sunlit", "sunlit"),
    "eclipse": ("sunlit", "sunlit"),
    "sigma_BN": ("attitude", "attitude"),
    "BN": ("attitude", "attitude"),
    "r_BN_N": ("orbit", "orbit position"),
    "v_BN_N": ("orbit", "orbit position"),
    "orbit_phase": ("orbit", "orbit position"),
}


@dataclass(frozen=True)
class FeatureGroup:
    """Observation components an operator reads as one feature.

    Attributes:
        key: Stable identifier (``battery``, ``wheel[rw_x]``, ``body_rate``, ``sunlit``...).
        label: What the console prints (``battery %``, ``wheel rw_x saturation %``).
        columns: Positions of the group's components in the observation vector.
    """

    key: str
    label: str
    columns: tuple[int, ...]


def feature_groups(spec: ObservationSpec, wheel_names: Sequence[str] = ()) -> list[FeatureGroup]:
    """The operator feature groups of an observation spec, in first-appearance order.

    Args:
        spec: The observation spec the policy was trained on.
        wheel_names: Reaction wheel names in the order of ``wheel_speed_fraction[i]`` (the
            mission's); without them wheels are called ``0``, ``1``, ...
    """
    order: list[str] = []
    labels: dict[str, str] = {}
    cols: dict[str, list[int]] = {}
    wheel = 0
    for i, comp in enumerate(spec.components):
        if comp.feature == "wheel_speed_fraction":
            name = wheel_names[wheel] if wheel < len(wheel_names) else str(wheel)
            key, label = f"wheel[{name}]", f"wheel {name} saturation %"
            wheel += 1
        else:
            key, label = _GROUPS.get(comp.feature, (comp.feature, comp.feature))
        if key not in cols:
            order.append(key)
            labels[key] = label
            cols[key] = []
        cols[key].append(i)
    return [FeatureGroup(k, labels[k], tuple(cols[k])) for k in order]


def readings(
    spec: ObservationSpec, obs: np.ndarray, wheel_names: Sequence[str] = ()
) -> dict[str, str]:
    """What each group reads in operator units, for one normalised observation ``(d,)``.

    Returns:
        Group key -> text (``"34 %"``, ``"1.20 deg/s"``, ``"yes"``...).
    """
    obs = np.asarray(obs, dtype=np.float64)
    raw = obs * np.array([c.scale for c in spec.components])
    out: dict[str, str] = {}
    for g in feature_groups(spec, wheel_names):
        v = raw[list(g.columns)]
        if g.key == "battery" or g.key.startswith("wheel["):
            out[g.key] = f"{100.0 * float(np.max(np.abs(v))):.0f} %"
        elif g.key == "body_rate":
            out[g.key] = f"{np.degrees(float(np.linalg.norm(v))):.2f} deg/s"
        elif g.key == "sunlit":
            out[g.key] = "yes" if sunlit(spec, obs) else "no (umbra)"
        elif g.key == "orbit" and "r_BN_N" in {spec.components[i].feature for i in g.columns}:
            r = raw[spec.feature_slice("r_BN_N")]
            out[g.key] = f"|r| {float(np.linalg.norm(r)) / 1000.0:.0f} km"
        else:
            out[g.key] = ", ".join(f"{x:.3g}" for x in v)
    return out


def sunlit(spec: ObservationSpec, obs: np.ndarray) -> bool | None:
    """Whether a normalised observation is sunlit (None when it observes no lighting)."""
    names = {c.feature for c in spec.components}
    obs = np.asarray(obs, dtype=np.float64)
    if "sun_B" in names:
        sl = spec.feature_slice("sun_B")
        scale = np.array([c.scale for c in spec.components[sl]])
        return bool(np.linalg.norm(obs[sl] * scale) > 0.5)
    if "eclipse" in names:
        i = spec.index("eclipse")
        return bool(obs[i] * spec.components[i].scale < 0.5)
    return None
