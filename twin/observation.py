"""The observation: built from the mission's observation spec, never by bare index.

Each feature of :data:`schemas.features.FEATURES` has one extractor from a
:class:`~twin.state.BatchState`, giving raw SI values; :func:`observe` divides each component by
its spec ``scale`` and lays the features out in spec order.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from schemas.mission import MissionConfig
from schemas.specs import ObservationSpec
from twin.physics.attitude import cross, dcm_to_mrp, matvec
from twin.plant import Plant
from twin.state import BatchState, SatState


def _orbit_phase(r_N: np.ndarray, v_N: np.ndarray) -> np.ndarray:
    """(cos u, sin u) of the argument of latitude u (time of day in orbit, from r and v)."""
    h = cross(r_N, v_N)
    h_hat = h / np.linalg.norm(h, axis=-1, keepdims=True)
    node = cross(np.broadcast_to([0.0, 0.0, 1.0], h.shape), h)
    norm = np.linalg.norm(node, axis=-1, keepdims=True)
    node = np.where(norm > 1e-12 * np.linalg.norm(h, axis=-1, keepdims=True),
                    node / np.maximum(norm, 1e-300), [1.0, 0.0, 0.0])
    u = np.arctan2(np.sum(h_hat * cross(node, r_N), -1), np.sum(node * r_N, -1))
    return np.stack((np.cos(u), np.sin(u)), axis=-1)


def _sigma_BN() -> Callable[[BatchState], np.ndarray]:
    """MRPs of the batch: compiled when numba is there (the same bits), else numpy."""
    from twin.engines import fast_kernel

    if not fast_kernel.available():
        return lambda b: dcm_to_mrp(b.BN)

    def sigma(b: BatchState) -> np.ndarray:
        out = np.empty((len(b.BN), 3))
        fast_kernel.dcm_to_mrp(b.BN, out)
        return out

    return sigma


def feature_extractors(plant: Plant) -> dict[str, Callable[[BatchState], np.ndarray]]:
    """Raw SI value of each feature, shape (n, components)."""
    n_w = plant.n_wheels
    cap, w_max = plant.capacity_J, plant.wheel_max_speed
    return {
        "BN": lambda b: b.BN.reshape(-1, 9),
        "sigma_BN": _sigma_BN(),
        "omega_BN_B": lambda b: b.omega_B,
        "r_BN_N": lambda b: b.r_N,
        "v_BN_N": lambda b: b.v_N,
        "battery_charge_fraction": lambda b: (b.charge_J / cap)[:, None],
        "wheel_speed_fraction": lambda b: (b.wheel_speeds / w_max).reshape(-1, n_w),
        # A coarse sun sensor: the Sun's direction when sunlit, the zero vector in umbra.
        "sun_B": lambda b: matvec(b.BN, b.sun_N) * (b.sunlit >= 0.5)[:, None],
        "eclipse": lambda b: (b.sunlit < 0.5).astype(float)[:, None],
        "orbit_phase": lambda b: _orbit_phase(b.r_N, b.v_N),
    }


class Observer:
    """Turns batch states into observation vectors following one :class:`ObservationSpec`."""

    def __init__(self, spec: ObservationSpec, plant: Plant):
        self.spec = spec
        extract = feature_extractors(plant)
        features: list[str] = []
        for c in spec.components:
            if not features or features[-1] != c.feature:
                features.append(c.feature)
        self._parts = [(extract[f], spec.feature_slice(f)) for f in features]
        self._scale = np.array([c.scale for c in spec.components])

    def __call__(self, batch: BatchState) -> np.ndarray:
        return self.finish(self.raw(batch))

    def raw(self, batch: BatchState) -> np.ndarray:
        """[SI] The features before scaling, shape (n, spec.size) (sensor errors act here)."""
        raw = np.empty((len(batch.t_s), self.spec.size))
        for fn, sl in self._parts:
            raw[:, sl] = fn(batch)
        return raw

    def finish(self, raw: np.ndarray) -> np.ndarray:
        """Observation vectors from :meth:`raw` features: each divided by its scale."""
        return (raw / self._scale).astype(np.float32)


def observe(batch: BatchState, spec: ObservationSpec, plant: Plant) -> np.ndarray:
    """Observation vectors (n, spec.size), each component raw SI value / its scale."""
    return Observer(spec, plant)(batch)


def observation_of(state: SatState, mission: MissionConfig) -> np.ndarray:
    """The observation vector of one :class:`SatState` (for telemetry and validation tools)."""
    plant = Plant.from_mission(mission)
    b = BatchState.zeros(1, plant.n_wheels)
    b.BN[0] = state.BN
    b.omega_B[0] = state.omega_BN_B
    b.r_N[0], b.v_N[0] = state.r_BN_N, state.v_BN_N
    b.charge_J[0] = state.battery_charge_J
    b.wheel_speeds[0] = state.wheel_speeds
    b.sun_N[0] = state.BN.T @ state.sun_B
    b.sunlit[0] = 0.0 if state.eclipse else 1.0
    return observe(b, mission.observation_spec, plant)[0]
