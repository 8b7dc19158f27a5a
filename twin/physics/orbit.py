"""The orbit: analytic two-body motion with J2 secular drift of the node, perigee and mean motion.

Mean elements advance linearly (Vallado, *Fundamentals of Astrodynamics*, eqs. 9-41):

- ``dRAAN/dt = -3/2 n J2 (R/p)^2 cos i``
- ``dargp/dt = 3/4 n J2 (R/p)^2 (5 cos^2 i - 1)``
- ``dM/dt = n [1 + 3/4 J2 (R/p)^2 sqrt(1 - e^2) (3 cos^2 i - 1)]``

and the position follows from Kepler's equation. Short-period J2 terms (about 10 km in
position at 500 km) are left out; that is a few seconds in eclipse timing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from schemas.orbit import J2_EARTH, MU_EARTH, R_EARTH, Orbit


@dataclass(frozen=True)
class OrbitModel:
    """Mean elements and their secular rates.

    Attributes:
        a_m: [m] Semi-major axis.
        e: Eccentricity.
        i_rad: [rad] Inclination.
        raan_rad: [rad] RAAN at epoch.
        argp_rad: [rad] Argument of perigee at epoch.
        raan_rate: [rad/s] Nodal regression rate.
        argp_rate: [rad/s] Apsidal rotation rate.
        mean_motion: [rad/s] Mean-anomaly rate including the J2 correction.
    """

    a_m: float
    e: float
    i_rad: float
    raan_rad: float
    argp_rad: float
    raan_rate: float
    argp_rate: float
    mean_motion: float

    @classmethod
    def from_orbit(cls, orbit: Orbit) -> OrbitModel:
        el = orbit.elements
        a, e, i = el["a"], el["e"], el["i"]
        n = np.sqrt(MU_EARTH / a**3)
        raan_rate = argp_rate = 0.0
        mean_motion = n
        if orbit.j2:
            p = a * (1.0 - e * e)
            k = J2_EARTH * (R_EARTH / p) ** 2
            ci = np.cos(i)
            raan_rate = -1.5 * n * k * ci
            argp_rate = 0.75 * n * k * (5.0 * ci * ci - 1.0)
            mean_motion = n * (1.0 + 0.75 * k * np.sqrt(1.0 - e * e) * (3.0 * ci * ci - 1.0))
        return cls(a, e, i, el["raan"], el["argp"], raan_rate, argp_rate, float(mean_motion))

    @property
    def period_s(self) -> float:
        """[s] Anomalistic period (two-body with the J2 mean-motion correction)."""
        return 2.0 * np.pi / self.mean_motion

    def mean_anomaly_of(self, true_anomaly_rad: np.ndarray) -> np.ndarray:
        """[rad] Mean anomaly of a true anomaly."""
        e = self.e
        E = 2.0 * np.arctan2(np.sqrt(1 - e) * np.sin(true_anomaly_rad / 2),
                             np.sqrt(1 + e) * np.cos(true_anomaly_rad / 2))
        return E - e * np.sin(E)

    def state(self, M0_rad: np.ndarray, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Position [m] and velocity [m/s] in inertial axes at ``t_s`` after the epoch.

        Args:
            M0_rad: Mean anomaly at the epoch, broadcastable against ``t_s``.
            t_s: [s] Time since the orbit epoch.
        """
        e = self.e
        M = M0_rad + self.mean_motion * t_s
        raan = self.raan_rad + self.raan_rate * t_s
        argp = self.argp_rad + self.argp_rate * t_s
        if e == 0.0:
            u = argp + M
            r_mag = np.full_like(u, self.a_m)
            rdot = np.zeros_like(u)
            h = np.sqrt(MU_EARTH * self.a_m)
        else:
            E = M.copy() if isinstance(M, np.ndarray) else np.array(M, dtype=float)
            for _ in range(8):
                E = E - (E - e * np.sin(E) - M) / (1.0 - e * np.cos(E))
            nu = 2.0 * np.arctan2(np.sqrt(1 + e) * np.sin(E / 2), np.sqrt(1 - e) * np.cos(E / 2))
            p = self.a_m * (1.0 - e * e)
            r_mag = p / (1.0 + e * np.cos(nu))
            h = np.sqrt(MU_EARTH * p)
            rdot = MU_EARTH / h * e * np.sin(nu)
            u = argp + nu
        cu, su = np.cos(u), np.sin(u)
        cO, sO = np.cos(raan), np.sin(raan)
        ci, si = np.cos(self.i_rad), np.sin(self.i_rad)
        # Unit radial and along-track (in-plane, perpendicular to r) directions.
        r_hat = np.stack((cO * cu - sO * su * ci, sO * cu + cO * su * ci, su * si), axis=-1)
        t_hat = np.stack((-cO * su - sO * cu * ci, -sO * su + cO * cu * ci, cu * si), axis=-1)
        r = r_mag[..., None] * r_hat
        v = rdot[..., None] * r_hat + (h / r_mag)[..., None] * t_hat
        return r, v

    def argument_of_latitude(self, M0_rad: np.ndarray, t_s: np.ndarray) -> np.ndarray:
        """[rad] Argument of latitude (exact for circular orbits, mean for eccentric ones)."""
        return self.argp_rad + self.argp_rate * t_s + M0_rad + self.mean_motion * t_s
