"""The orbit: Brouwer mean elements drifting secularly under J2, with the first-order
short-period terms added back wherever a position is evaluated.

One mission file means one orbit on every engine. The file's elements are read as osculating
(the default), as mean (``orbit.elements: mean``), or come from SGP4 at a TLE's epoch; they are
turned into Brouwer mean elements once, and the position at any time is

1. the mean elements advanced at Brouwer's secular rates, J2 to second order (Brouwer 1959,
   eqs. for ``l''``, ``g''``, ``h''`` with J3..J5 dropped):

   - ``dM/dt = n [1 + 3/2 g eta (3c^2 - 1) + 3/32 g^2 eta (-15 + 16 eta + 25 eta^2
     + (30 - 96 eta - 90 eta^2) c^2 + (105 + 144 eta + 25 eta^2) c^4)]``
   - ``dargp/dt = n [3/2 g (5c^2 - 1) + 3/32 g^2 (-35 + 24 eta + 25 eta^2
     + (90 - 192 eta - 126 eta^2) c^2 + (385 + 360 eta + 45 eta^2) c^4)]``
   - ``dRAAN/dt = n [-3 g c + 3/8 g^2 ((-5 + 12 eta + 9 eta^2) c + (-35 - 36 eta - 5 eta^2) c^3)]``

   with ``g = J2/2 (R/p)^2``, ``eta = sqrt(1 - e^2)``, ``c = cos i``, ``n = sqrt(mu/a^3)``;
2. mapped to osculating elements by the first-order Brouwer-Lyddane map (Schaub & Junkins,
   *Analytical Mechanics of Space Systems*, appendix F, eqs. F.1-F.22; Lyddane's form, so small
   eccentricities are regular), which :func:`osculating_to_mean` inverts by iteration;
3. turned into position and velocity by Kepler's equation.

The result follows a point mass + J2 orbit (the force model of the Basilisk engine); what is
left is of order J2^2 in the periodic terms. The long-period terms divide by ``1 - 5 cos^2 i``,
so inclinations within :data:`CRITICAL_MARGIN` of the critical 63.43 deg (116.57 deg) are refused.

Frames: every engine's inertial axes are the Earth's mean equator and equinox of J2000 (EME2000);
a TLE's start comes from :mod:`twin.physics.tle` (SGP4, TEME -> J2000).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from schemas.orbit import J2_EARTH, MU_EARTH, R_EARTH, Orbit

try:  # the map below also runs compiled inside twin.engines.fast_kernel
    from numba.extending import register_jitable
except ImportError:  # pragma: no cover - numba is optional; the functions stay plain numpy

    def register_jitable(fn):
        return fn

#: Newton iterations of Kepler's equation from a second-order start (to rounding for e <= 0.3).
KEPLER_ITERATIONS = 3
#: Fixed-point iterations of the mean -> osculating map's inverse.
INVERSE_ITERATIONS = 12
#: [rad] Largest phase of the short-period terms (twice the mean anomaly's) between two exact
#: nodes of ``OrbitModel.interval_states``.
NODE_PHASE = 0.7
#: Smallest ``|1 - 5 cos^2 i|`` the long-period terms accept (about 0.7 deg from critical).
CRITICAL_MARGIN = 0.05


class Elements(NamedTuple):
    """Classical elements, SI (scalars or arrays of one shape).

    Attributes:
        a: [m] Semi-major axis.
        e: Eccentricity.
        i: [rad] Inclination.
        raan: [rad] Right ascension of the ascending node.
        argp: [rad] Argument of perigee.
        M: [rad] Mean anomaly.
    """

    a: np.ndarray
    e: np.ndarray
    i: np.ndarray
    raan: np.ndarray
    argp: np.ndarray
    M: np.ndarray


# ------------------------------------------------------------------------------------ Kepler
@register_jitable
def eccentric_anomaly(M, e):
    """[rad] Eccentric anomaly of mean anomaly ``M``: a fixed number of Newton steps, so the
    same code runs on arrays and compiled on scalars (``twin.engines.fast_kernel``)."""
    E = M + e * np.sin(M) * (1.0 + e * np.cos(M))
    for _ in range(KEPLER_ITERATIONS):
        E = E - (E - e * np.sin(E) - M) / (1.0 - e * np.cos(E))
    return E


@register_jitable
def true_from_eccentric(E, e):
    """[rad] True anomaly, continuous with ``E`` (no wrap between them)."""
    beta = e / (1.0 + np.sqrt(1.0 - e * e))
    return E + 2.0 * np.arctan2(beta * np.sin(E), 1.0 - beta * np.cos(E))


def eccentric_from_true(f, e):
    """[rad] Eccentric anomaly of a true anomaly, continuous with ``f``."""
    beta = e / (1.0 + np.sqrt(1.0 - e * e))
    return f - 2.0 * np.arctan2(beta * np.sin(f), 1.0 + beta * np.cos(f))


# ------------------------------------------------------------------------- the J2 short period
@register_jitable
def mean_to_osculating_raw(a, e, i, raan, argp, M, gamma):
    """The Brouwer-Lyddane map, S&J eqs. F.1-F.22, on plain floats or arrays.

    ``gamma = +J2`` maps mean to osculating elements, ``-J2`` is the first-order inverse. Returns
    ``(a, e, i, raan, argp, M, E)`` of the result (``E`` its eccentric anomaly). Written with
    numpy ufuncs only, so ``twin.engines.fast_kernel`` compiles this very function.
    """
    E0 = eccentric_anomaly(M, e)
    f = true_from_eccentric(E0, e)
    g2 = 0.5 * gamma * (R_EARTH / a) ** 2
    e2 = e * e
    eta2 = 1.0 - e2
    eta = np.sqrt(eta2)
    eta3 = eta2 * eta
    gp = g2 / (eta2 * eta2)
    c = np.cos(i)
    c2 = c * c
    c4 = c2 * c2
    s2 = 1.0 - c2
    q = 1.0 - 5.0 * c2
    cf, sf = np.cos(f), np.sin(f)
    a_r = (1.0 + e * cf) / eta2
    w2 = 2.0 * argp
    c2w, s2w = np.cos(w2), np.sin(w2)
    c2wf, s2wf = np.cos(w2 + f), np.sin(w2 + f)
    c2w2f, s2w2f = np.cos(w2 + 2.0 * f), np.sin(w2 + 2.0 * f)
    c2w3f, s2w3f = np.cos(w2 + 3.0 * f), np.sin(w2 + 3.0 * f)
    center = f - M + e * sf  # f - M + e sin f, with f continuous with M
    long1 = 1.0 - 11.0 * c2 - 40.0 * c4 / q
    long2 = 11.0 + 80.0 * c2 / q + 200.0 * c4 / (q * q)
    cube = 3.0 * cf + 3.0 * e * cf * cf + e2 * cf * cf * cf
    a_new = a + a * g2 * ((3.0 * c2 - 1.0) * (a_r**3 - 1.0 / eta3) + 3.0 * s2 * a_r**3 * c2w2f)
    de1 = gp / 8.0 * e * eta2 * long1 * c2w
    de = de1 + 0.5 * eta2 * (
        g2 * ((3.0 * c2 - 1.0) / (eta3 * eta3) * (e * eta + e / (1.0 + eta) + cube)
              + 3.0 * s2 / (eta3 * eta3) * (e + cube) * c2w2f)
        - gp * s2 * (3.0 * c2wf + c2w3f)
    )
    sin_i = np.sqrt(s2)
    di = (-e * de1 / eta2 * c / np.maximum(sin_i, 1e-12)
          + 0.5 * gp * c * sin_i * (3.0 * c2w2f + 3.0 * e * c2wf + e * c2w3f))
    short = 3.0 * s2w2f + 3.0 * e * s2wf + e * s2w3f
    d_raan = -gp / 8.0 * e2 * c * long2 * s2w - 0.5 * gp * c * (6.0 * center - short)
    lam = (M + argp + raan + gp / 8.0 * eta3 * long1 * s2w
           - gp / 16.0 * (2.0 + e2 - 11.0 * (2.0 + 3.0 * e2) * c2 - 40.0 * (2.0 + 5.0 * e2) * c4 / q
                          - 400.0 * e2 * c4 * c2 / (q * q)) * s2w
           + gp / 4.0 * (-6.0 * q * center + (3.0 - 5.0 * c2) * short)
           + d_raan)
    are = a_r * eta
    e_dM = (gp / 8.0 * e * eta3 * long1 * s2w
            - gp / 4.0 * eta3 * (2.0 * (3.0 * c2 - 1.0) * (are * are + a_r + 1.0) * sf
                                 + 3.0 * s2 * ((-are * are - a_r + 1.0) * s2wf
                                               + (are * are + a_r + 1.0 / 3.0) * s2w3f)))
    sM, cM = np.sin(M), np.cos(M)
    d1 = (e + de) * sM + e_dM * cM
    d2 = (e + de) * cM - e_dM * sM
    M_new = np.arctan2(d1, d2)
    e_new = np.sqrt(d1 * d1 + d2 * d2)
    si2, ci2 = np.sin(0.5 * i), np.cos(0.5 * i)
    sO, cO = np.sin(raan), np.cos(raan)
    k = si2 + 0.5 * ci2 * di
    d3 = k * sO + si2 * d_raan * cO
    d4 = k * cO - si2 * d_raan * sO
    raan_new = np.arctan2(d3, d4)
    i_new = 2.0 * np.arcsin(np.minimum(np.sqrt(d3 * d3 + d4 * d4), 1.0))
    argp_new = lam - M_new - raan_new
    E_new = eccentric_anomaly(M_new, e_new)
    return a_new, e_new, i_new, raan_new, argp_new, M_new, E_new


#: Largest eccentricity the fixed Kepler iterations solve to rounding.
MAX_ECCENTRICITY = 0.5


def check_elements(e: float, i_rad: float) -> None:
    """Refuse what the model cannot follow: an eccentricity past :data:`MAX_ECCENTRICITY`, an
    inclination where the long-period terms blow up (see the module docstring)."""
    if e > MAX_ECCENTRICITY:
        _refuse("orbit.eccentricity",
                f"{e:.3f}, but the twin's orbit model takes e <= {MAX_ECCENTRICITY}")
    if abs(1.0 - 5.0 * math.cos(i_rad) ** 2) < CRITICAL_MARGIN:
        _refuse("orbit.inclination",
                f"{math.degrees(i_rad):.2f} deg is within about 0.7 deg of the critical "
                "inclination (63.43 or 116.57 deg), where the twin's J2 theory is singular")


def _refuse(field: str, message: str) -> None:
    from schemas.errors import ConfigError, Problem

    raise ConfigError([Problem("mission", field, message)])


def mean_to_osculating(mean: Elements, j2: float = J2_EARTH) -> Elements:
    """Osculating elements of Brouwer mean elements (first order in J2)."""
    a, e, i, raan, argp, M, _ = mean_to_osculating_raw(*(np.asarray(x, float) for x in mean), j2)
    return Elements(a, e, i, raan, argp, M)


def _nonsingular(el: Elements) -> np.ndarray:
    return np.stack([el.a, el.e * np.cos(el.argp), el.e * np.sin(el.argp), el.i, el.raan,
                     el.argp + el.M], axis=-1)


def _wrap(x):
    return (x + np.pi) % (2.0 * np.pi) - np.pi


def osculating_to_mean(osc: Elements, j2: float = J2_EARTH) -> Elements:
    """Brouwer mean elements whose :func:`mean_to_osculating` image is ``osc``.

    Fixed-point iteration on the map itself (a contraction of order J2), in the nonsingular
    variables ``(a, e cos w, e sin w, i, raan, w + M)``, so near-circular orbits converge.
    """
    osc = Elements(*(np.asarray(x, dtype=float) for x in osc))
    target = _nonsingular(osc)
    x = target.copy()
    for _ in range(INVERSE_ITERATIONS):
        e = np.hypot(x[..., 1], x[..., 2])
        argp = np.arctan2(x[..., 2], x[..., 1])
        guess = Elements(x[..., 0], e, x[..., 3], x[..., 4], argp, x[..., 5] - argp)
        err = target - _nonsingular(mean_to_osculating(guess, j2))
        err[..., 4:] = _wrap(err[..., 4:])
        x = x + err
    e = np.hypot(x[..., 1], x[..., 2])
    argp = np.arctan2(x[..., 2], x[..., 1])
    return Elements(x[..., 0], e, x[..., 3], x[..., 4], argp, x[..., 5] - argp)


# ------------------------------------------------------------------------ elements <-> state
def state_from_elements(el: Elements, E=None) -> tuple[np.ndarray, np.ndarray]:
    """Position [m] and velocity [m/s] (two-body) of classical elements; shape (..., 3)."""
    a, e, i, raan, argp, M = (np.asarray(x, dtype=float) for x in el)
    if E is None:
        E = eccentric_anomaly(M, e)
    eta = np.sqrt(1.0 - e * e)
    cE, sE = np.cos(E), np.sin(E)
    r_mag = a * (1.0 - e * cE)
    x, y = a * (cE - e), a * eta * sE
    k = np.sqrt(MU_EARTH * a) / r_mag
    vx, vy = -k * sE, k * eta * cE
    cO, sO, ci, si, cw, sw = (np.cos(raan), np.sin(raan), np.cos(i), np.sin(i), np.cos(argp),
                              np.sin(argp))
    P = np.stack((cO * cw - sO * sw * ci, sO * cw + cO * sw * ci, sw * si), axis=-1)
    Q = np.stack((-cO * sw - sO * cw * ci, -sO * sw + cO * cw * ci, cw * si), axis=-1)
    r = x[..., None] * P + y[..., None] * Q
    v = vx[..., None] * P + vy[..., None] * Q
    return r, v


def elements_from_state(r_N: np.ndarray, v_N: np.ndarray) -> Elements:
    """Osculating classical elements of one position [m] and velocity [m/s] (two-body).

    A circular orbit gets ``argp = 0`` and its argument of latitude as ``M``.
    """
    r = np.asarray(r_N, dtype=float)
    v = np.asarray(v_N, dtype=float)
    h = np.cross(r, v)
    node = np.cross([0.0, 0.0, 1.0], h)
    rn, hn = float(np.linalg.norm(r)), float(np.linalg.norm(h))
    e_vec = np.cross(v, h) / MU_EARTH - r / rn
    e = float(np.linalg.norm(e_vec))
    a = 1.0 / (2.0 / rn - float(v @ v) / MU_EARTH)
    i = math.acos(max(-1.0, min(1.0, h[2] / hn)))
    raan = math.atan2(node[1], node[0]) if np.linalg.norm(node) > 1e-12 * hn else 0.0
    n_hat = np.array([math.cos(raan), math.sin(raan), 0.0])
    m_hat = np.cross(h / hn, n_hat)
    u = math.atan2(float(r @ m_hat), float(r @ n_hat))  # argument of latitude
    if e < 1e-12:
        return Elements(a, 0.0, i, raan, 0.0, u % (2 * math.pi))
    argp = math.atan2(float(e_vec @ m_hat), float(e_vec @ n_hat))
    f = u - argp
    E = eccentric_from_true(f, e)
    return Elements(a, e, i, raan, argp % (2 * math.pi), (E - e * math.sin(E)) % (2 * math.pi))


# ------------------------------------------------------------------------------- the model
def secular_rates(a: float, e: float, i: float, j2: float = J2_EARTH) -> tuple[float, float, float]:
    """[rad/s] Brouwer's secular rates of (RAAN, argp, M), J2 to second order (module docstring)."""
    n = math.sqrt(MU_EARTH / a**3)
    eta2 = 1.0 - e * e
    eta = math.sqrt(eta2)
    g = 0.5 * j2 * (R_EARTH / (a * eta2)) ** 2
    c = math.cos(i)
    c2 = c * c
    dM = n * (1.0 + 1.5 * g * eta * (3.0 * c2 - 1.0) + 3.0 / 32.0 * g * g * eta * (
        -15.0 + 16.0 * eta + 25.0 * eta2 + (30.0 - 96.0 * eta - 90.0 * eta2) * c2
        + (105.0 + 144.0 * eta + 25.0 * eta2) * c2 * c2))
    dw = n * (1.5 * g * (5.0 * c2 - 1.0) + 3.0 / 32.0 * g * g * (
        -35.0 + 24.0 * eta + 25.0 * eta2 + (90.0 - 192.0 * eta - 126.0 * eta2) * c2
        + (385.0 + 360.0 * eta + 45.0 * eta2) * c2 * c2))
    dO = n * (-3.0 * g * c + 3.0 / 8.0 * g * g * (
        (-5.0 + 12.0 * eta + 9.0 * eta2) * c + (-35.0 - 36.0 * eta - 5.0 * eta2) * c2 * c))
    return dO, dw, dM


def initial_mean_elements(orbit: Orbit) -> Elements:
    """The Brouwer mean elements at ``orbit``'s epoch, however the file gives them."""
    kind = orbit.element_kind
    if kind == "tle":
        from twin.physics.tle import tle_state

        _, r, v = tle_state(orbit.tle)
        given = elements_from_state(r, v)
    else:
        el = orbit.keplerian
        e = el["e"]
        E = eccentric_from_true(el["nu"], e)
        given = Elements(el["a"], e, el["i"], el["raan"], el["argp"], E - e * math.sin(E))
    given = Elements(*(float(x) for x in given))
    if not orbit.j2:
        check_elements(given.e, math.pi / 2)
        return given
    check_elements(given.e, given.i)
    if kind == "mean":
        return given
    return Elements(*(float(x) for x in osculating_to_mean(given)))


@dataclass(frozen=True)
class OrbitModel:
    """Mean elements, their secular rates, and the short-period map (module docstring).

    Attributes:
        a_m: [m] Mean semi-major axis.
        e: Mean eccentricity.
        i_rad: [rad] Mean inclination.
        raan_rad: [rad] Mean RAAN at epoch.
        argp_rad: [rad] Mean argument of perigee at epoch.
        M0_rad: [rad] Mean anomaly at epoch (the file's phase).
        raan_rate: [rad/s] Nodal regression rate.
        argp_rate: [rad/s] Apsidal rotation rate.
        mean_motion: [rad/s] Mean-anomaly rate.
        j2: [1] J2 of the short-period terms (0: two-body).
    """

    a_m: float
    e: float
    i_rad: float
    raan_rad: float
    argp_rad: float
    M0_rad: float
    raan_rate: float
    argp_rate: float
    mean_motion: float
    j2: float

    @classmethod
    def from_orbit(cls, orbit: Orbit) -> OrbitModel:
        mean = initial_mean_elements(orbit)
        a, e, i = mean.a, mean.e, mean.i
        if orbit.j2:
            raan_rate, argp_rate, mean_motion = secular_rates(a, e, i)
        else:
            raan_rate, argp_rate, mean_motion = 0.0, 0.0, math.sqrt(MU_EARTH / a**3)
        return cls(a, e, i, mean.raan, mean.argp, mean.M % (2 * math.pi), raan_rate, argp_rate,
                   mean_motion, J2_EARTH if orbit.j2 else 0.0)

    @property
    def period_s(self) -> float:
        """[s] Anomalistic period (the mean anomaly's)."""
        return 2.0 * np.pi / self.mean_motion

    def mean_anomaly_of(self, true_anomaly_rad: np.ndarray) -> np.ndarray:
        """[rad] Mean anomaly of a true anomaly (of the mean orbit)."""
        E = eccentric_from_true(np.asarray(true_anomaly_rad, dtype=float), self.e)
        return E - self.e * np.sin(E)

    def mean_elements(self, M0_rad: np.ndarray, t_s: np.ndarray) -> Elements:
        """Mean elements ``t_s`` after the epoch from mean anomaly ``M0_rad`` at the epoch."""
        t = np.asarray(t_s, dtype=float)
        M = np.asarray(M0_rad, dtype=float) + self.mean_motion * t
        shape = np.broadcast(M, t).shape
        return Elements(np.full(shape, self.a_m), np.full(shape, self.e),
                        np.full(shape, self.i_rad), np.broadcast_to(
                            self.raan_rad + self.raan_rate * t, shape),
                        np.broadcast_to(self.argp_rad + self.argp_rate * t, shape),
                        np.broadcast_to(M, shape))

    def state(self, M0_rad: np.ndarray, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Position [m] and velocity [m/s] in inertial axes (J2000) at ``t_s`` after the epoch.

        Args:
            M0_rad: Mean anomaly at the epoch, broadcastable against ``t_s``.
            t_s: [s] Time since the orbit epoch.
        """
        mean = self.mean_elements(M0_rad, t_s)
        if self.j2 == 0.0:
            return state_from_elements(mean)
        a, e, i, raan, argp, M, E = mean_to_osculating_raw(*mean, self.j2)
        return state_from_elements(Elements(a, e, i, raan, argp, M), E)

    def mean_state(self, M0_rad: np.ndarray, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Position [m] of the mean elements (two-body, no short-period terms) and its time
        derivative [m/s] (the secular drift of the node and perigee included)."""
        mean = self.mean_elements(M0_rad, t_s)
        r, v = state_from_elements(mean)
        n0 = math.sqrt(MU_EARTH / self.a_m**3)
        h = np.cross(r, v)
        h /= np.sqrt(np.sum(h * h, axis=-1, keepdims=True))
        z_cross_r = np.stack((-r[..., 1], r[..., 0], np.zeros_like(r[..., 0])), axis=-1)
        rdot = v * (self.mean_motion / n0) + self.raan_rate * z_cross_r + self.argp_rate * np.cross(
            h, r)
        return r, rdot

    def interval_states(
        self, M0_rad: np.ndarray, t0_s: np.ndarray, offsets_s: np.ndarray, nodes_s: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`state` at ``t0_s[:, None] + offsets_s``, the short-period part interpolated.

        The osculating state is exact at the ``nodes_s`` (offsets from ``t0_s``, the first 0,
        the last the interval's end); in between, its difference from :meth:`mean_state` (a
        smooth function with the orbit's twice-per-revolution period) is interpolated by cubic
        Hermite polynomials on its values and rates at the nodes. This is what the fast engine
        samples at every eclipse step (``twin.engines.fast_kernel`` does the same arithmetic).

        Returns:
            Position [m] and velocity [m/s], shape ``(n, len(offsets_s), 3)``.
        """
        M0 = np.asarray(M0_rad, dtype=float)[:, None]
        t0 = np.asarray(t0_s, dtype=float)[:, None]
        r_m, rd_m = self.mean_state(M0, t0 + offsets_s[None, :])
        if self.j2 == 0.0:
            return r_m, rd_m
        r_o, v_o = self.state(M0, t0 + nodes_s[None, :])
        r_n, rd_n = self.mean_state(M0, t0 + nodes_s[None, :])
        D, Dd = r_o - r_n, v_o - rd_n
        seg = np.clip(np.searchsorted(nodes_s, offsets_s, side="right") - 1, 0, len(nodes_s) - 2)
        h = np.diff(nodes_s)[seg]  # (k,)
        x = (offsets_s - nodes_s[seg]) / h
        x2, x3 = x * x, x * x * x
        h00, h10, h01, h11 = 2 * x3 - 3 * x2 + 1, x3 - 2 * x2 + x, 3 * x2 - 2 * x3, x3 - x2
        d00, d10, d01, d11 = 6 * x2 - 6 * x, 3 * x2 - 4 * x + 1, 6 * x - 6 * x2, 3 * x2 - 2 * x
        D0, D1, Dd0, Dd1 = D[:, seg], D[:, seg + 1], Dd[:, seg], Dd[:, seg + 1]
        hh = h[None, :, None]

        def w(c):
            return c[None, :, None]

        r = r_m + w(h00) * D0 + w(h10) * hh * Dd0 + w(h01) * D1 + w(h11) * hh * Dd1
        v = rd_m + (w(d00) * D0 + w(d01) * D1) / hh + w(d10) * Dd0 + w(d11) * Dd1
        return r, v

    def interval_nodes(self, interval_s: float) -> np.ndarray:
        """[s] The exact-state nodes of :meth:`interval_states` for one decision interval:
        evenly spaced, at most :data:`NODE_PHASE` rad of the short-period terms' phase apart."""
        count = max(1, math.ceil(2.0 * self.mean_motion * interval_s / NODE_PHASE - 1e-9))
        return np.linspace(0.0, interval_s, count + 1)

    def phase_of(self, r_N: np.ndarray, t_s: float) -> float:
        """[rad] The mean anomaly at the epoch that puts the model at ``r_N`` at ``t_s``
        (its argument of latitude in the model's plane; a few Newton steps on the map)."""
        r = np.asarray(r_N, dtype=float)

        def latitude(x: np.ndarray, t: float) -> float:
            raan = self.raan_rad + self.raan_rate * t
            ci, si = math.cos(self.i_rad), math.sin(self.i_rad)
            node = np.array([math.cos(raan), math.sin(raan), 0.0])
            m_hat = np.array([-math.sin(raan) * ci, math.cos(raan) * ci, si])
            return math.atan2(float(x @ m_hat), float(x @ node))

        u_target = latitude(r, t_s)
        argp = self.argp_rad + self.argp_rate * t_s
        M0 = float(self.mean_anomaly_of(u_target - argp)) - self.mean_motion * t_s
        for _ in range(8):
            r_model, _ = self.state(np.array(M0), np.array(t_s))
            M0 += float(_wrap(u_target - latitude(r_model, t_s)))
        return M0 % (2 * math.pi)
