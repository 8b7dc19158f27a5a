"""One spacecraft as a Basilisk simulation, built from the mission file with no data downloads.

Basilisk 2.12's helpers for SPICE, spherical-harmonic gravity files, WMM, albedo and atmosphere
tables fetch support data over the network and fail offline, so none of them is used:

- Sun: ``planetEphemeris`` propagating the Astronomical Almanac's low-precision geocentric solar
  elements (mean longitude, anomaly and obliquity at the epoch, with the equinox precessed back
  to J2000). Earth: a second ``planetEphemeris`` with ``zeroBase = "earth"`` (Earth at the
  origin) whose orientation is the IAU 1982 Greenwich mean sidereal angle.
- Gravity: point mass plus J2, the normalised coefficient ``C20 = -J2 / sqrt(5)`` set in memory
  on a ``SphericalHarmonicsGravityModel``. One gravitational parameter (``mu``) sets up the orbit
  and drives the gravity, else the orbit drifts by kilometres.
- Magnetic field: ``magneticFieldCenteredDipole`` with the degree-1 coefficients the native twin
  uses (:mod:`twin.physics.environment`), rotating with the Earth.
- Eclipse (conical, with penumbra), one ``simpleSolarPanel`` per panel, ``simpleBattery`` as the
  power bus, ``simplePowerSink`` loads and ``ReactionWheelPower`` per wheel.
- Flight software: ``mrpFeedback`` (integral off) and ``rwMotorTorque``; Sun pointing with
  ``locationPointing`` (the action's panel normal at the Sun); nadir with ``hillPoint`` and an
  ``attTrackingError`` offset to the native twin's nadir frame; inertial hold with
  ``inertial3D``; momentum dumping with ``mtbMomentumManagementSimple`` (``tau = -k h``),
  ``torque2Dipole``, ``dipoleMapping`` and an ``MtbEffector`` fed by a noiseless magnetometer.

Known traps handled here: a disabled flight-software task keeps its last output message, so the
wheel-torque, rod-dipole and guidance commands pass through *gateway* messages that are zeroed
whenever the action changes (Drift then applies no wheel torque; BSK-RL's Drift keeps the last
command). An action's set-up is re-applied only when the action changes.

Order in each tick, as BSK-RL orders its modules: the world, then the spacecraft integrates,
then the reaction-wheel effector reads the command, then the flight software writes a new one,
so a command computed from the state at ``t`` acts over ``[t + 1, t + 2]``. As BSK-RL's reset
does, a new simulation runs one tick at ``t = 0`` with no flight software, so every message
(eclipse, Sun, field) is written before the first observation.

The battery's charge is integrated here from the bus's net power at every simulation step, with
the mission's charge and discharge efficiencies, the rods' power (linear in |dipole|, as in the
native twin) and the charger's CC-CV taper (:func:`twin.physics.battery.charge_acceptance_W`, the
native engines' rule); ``simpleBattery`` itself has none of them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from datetime import datetime

import numpy as np

from schemas.mission import MissionConfig
from schemas.orbit import J2_EARTH, MU_EARTH, R_EARTH
from twin.physics.attitude import dcm_to_mrp, mrp_to_dcm
from twin.physics.battery import charge_acceptance_W
from twin.physics.environment import (
    AU_M,
    IGRF_G10_T,
    IGRF_G11_T,
    IGRF_H11_T,
    OMEGA_EARTH,
    SOLAR_FLUX_1AU,
    gmst_rad,
    seconds_since_j2000,
)

_DEG = math.pi / 180.0
#: The native twin's nadir frame in Hill axes: body x along track, y against the orbit normal,
#: z to nadir (rows are body axes in Hill components).
_BODY_IN_HILL = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [-1.0, 0.0, 0.0]])


@dataclass(frozen=True)
class InitialState:
    """Where a simulation starts (SI).

    Attributes:
        epoch: UTC time at simulation time 0.
        r_BN_N: [m] Position, inertial axes (Earth-centred J2000).
        v_BN_N: [m/s] Velocity.
        sigma_BN: MRPs of the body frame.
        omega_BN_B: [rad/s] Body rate.
        wheel_speeds: [rad/s] Wheel speeds.
        battery_charge_J: [J] Stored energy.
    """

    epoch: datetime
    r_BN_N: np.ndarray
    v_BN_N: np.ndarray
    sigma_BN: np.ndarray
    omega_BN_B: np.ndarray
    wheel_speeds: np.ndarray
    battery_charge_J: float


@dataclass(frozen=True)
class DipoleField:
    """The centred-dipole field model.

    Attributes:
        g10, g11, h11: [T] Degree-1 Gauss coefficients.
        radius_m: [m] Reference radius.
    """

    g10: float = IGRF_G10_T
    g11: float = IGRF_G11_T
    h11: float = IGRF_H11_T
    radius_m: float = R_EARTH


@dataclass
class Interval:
    """What happened over one ``run``: samples at every simulation step after its start.

    Attributes:
        t_s: [s] Simulation time of each sample.
        wheel_speeds: [rad/s] Shape (k, W).
        radius_m: [m] Orbital radius, shape (k,).
        r_BN_N: [m] Position, inertial axes, shape (k, 3).
        shadow_factor: Sunlit fraction of the Sun's disc (0 in umbra), shape (k,).
        charge_J: [J] Stored energy after each step, shape (k,).
        battery_power_W: [W] Power into the battery at the last step.
        magnetorquer_energy_J: [J] Rod energy used over the interval.
    """

    t_s: np.ndarray
    wheel_speeds: np.ndarray
    radius_m: np.ndarray
    r_BN_N: np.ndarray
    shadow_factor: np.ndarray
    charge_J: np.ndarray
    battery_power_W: float
    magnetorquer_energy_J: float


def sun_elements(epoch: datetime) -> dict[str, float]:
    """Geocentric solar orbital elements at ``epoch`` in J2000 equatorial axes (SI, radians).

    Astronomical Almanac low-precision solar coordinates (Vallado, algorithm 29): mean anomaly
    ``g``, longitude of perigee ``L - g``, obliquity ``eps``; the equinox of date is moved back to
    J2000 by the general precession in longitude (1.397 deg per century).
    """
    n = seconds_since_j2000(epoch) / 86400.0
    L = 280.460 + 0.9856474 * n
    g = 357.528 + 0.9856003 * n
    precession = 1.396971 * n / 36525.0
    eps = 23.439 - 4.0e-7 * n
    e = 0.016709
    E = g * _DEG
    for _ in range(20):
        E -= (E - e * math.sin(E) - g * _DEG) / (1.0 - e * math.cos(E))
    f = 2.0 * math.atan2(math.sqrt(1 + e) * math.sin(E / 2), math.sqrt(1 - e) * math.cos(E / 2))
    return {
        "a": 1.000001018 * AU_M,
        "e": e,
        "i": eps * _DEG,
        "Omega": 0.0,
        "omega": ((L - g - precession) % 360.0) * _DEG,
        "f": f,
    }


def elements_to_rv(mu: float, el: dict[str, float]) -> tuple[np.ndarray, np.ndarray]:
    """Position [m] and velocity [m/s] of Keplerian elements (a, e, i, raan, argp, nu)."""
    a, e, i, raan, argp, nu = (el[k] for k in ("a", "e", "i", "raan", "argp", "nu"))
    p = a * (1.0 - e * e)
    r = p / (1.0 + e * math.cos(nu))
    r_pf = np.array([r * math.cos(nu), r * math.sin(nu), 0.0])
    v_pf = math.sqrt(mu / p) * np.array([-math.sin(nu), e + math.cos(nu), 0.0])
    cO, sO, ci, si, cw, sw = (math.cos(raan), math.sin(raan), math.cos(i), math.sin(i),
                              math.cos(argp), math.sin(argp))
    R = np.array([
        [cO * cw - sO * sw * ci, -cO * sw - sO * cw * ci, sO * si],
        [sO * cw + cO * sw * ci, -sO * sw + cO * cw * ci, -cO * si],
        [sw * si, cw * si, ci],
    ])
    return R @ r_pf, R @ v_pf


class BasiliskSim:
    """One spacecraft of ``mission`` in Basilisk (see the module docstring).

    Args:
        mission: The mission (hardware, loads, control gains, actions).
        init: Initial state.
        mu: [m**3/s**2] Earth's gravitational parameter, for gravity and anything derived.
        dt_s: [s] Dynamics and flight-software step.
        field: Magnetic dipole coefficients (default: the native twin's).
        j2: Include J2 (default: ``mission.orbit.j2``).
        disturbances: Model the mission's gravity-gradient and residual-dipole torques.
    """

    def __init__(
        self,
        mission: MissionConfig,
        init: InitialState,
        *,
        mu: float = MU_EARTH,
        dt_s: float = 1.0,
        field: DipoleField | None = None,
        j2: bool | None = None,
        disturbances: bool = True,
    ):
        from Basilisk.architecture import messaging
        from Basilisk.utilities import SimulationBaseClass, macros

        self.mission = mission
        self.mu = float(mu)
        self.dt_s = float(dt_s)
        self._dt_ns = macros.sec2nano(self.dt_s)
        self._messaging = messaging
        self.field = field or DipoleField()
        self.j2 = mission.orbit.j2 if j2 is None else j2
        self.t_ns = 0
        self.action: int | None = None
        self.charge_J = float(init.battery_charge_J)
        self.capacity_J = float(mission.battery.capacity)
        self.eta_c = float(mission.battery.charge_efficiency)
        self.eta_d = float(mission.battery.discharge_efficiency)
        self.battery_power_W = 0.0
        self.epoch = init.epoch
        self.sim = SimulationBaseClass.SimBaseClass()
        self._add_processes()
        # The steps in this order: Basilisk runs models of equal priority in the order they are
        # added and sums the effectors in the order they are attached.
        self._add_ephemerides(init.epoch)
        self._add_magnetic_field()
        self._add_spacecraft(init)
        self._add_reaction_wheels(init.wheel_speeds)
        self._add_disturbance_torques(disturbances)
        self._add_magnetometer()
        self._add_torque_rods()
        self._add_residual_dipole(disturbances)
        self._add_eclipse()
        self._add_power()
        self._add_command_gateways()
        self._add_attitude_control()
        self._add_guidance()
        self._add_momentum_dumping()
        self._add_recorders()
        self.sim.InitializeSimulation()
        for name in self._fsw_tasks:
            self.sim.disableTask(name)
        # BSK-RL's reset: one tick at t = 0 with no flight software, which writes every message
        # (eclipse, Sun, field, states) before the first observation is read.
        self.sim.ConfigureStopTime(0)
        self.sim.ExecuteSimulation()
        for rec in self._recorders:
            rec.clear()

    # ------------------------------------------------------------------------------- tasks
    def _add_processes(self) -> None:
        """The dynamics task and one flight-software task per mode (enabled by ``apply``)."""
        sim = self.sim
        # World and dynamics run before the flight software in each tick (higher priority).
        dyn = sim.CreateNewProcess("dynamics", 200)
        fsw = sim.CreateNewProcess("fsw", 100)
        dyn.addTask(sim.CreateNewTask("dynTask", self._dt_ns))
        self._fsw_tasks = ("controlTask", "sunPointTask", "nadirPointTask", "inertialTask",
                           "trackingTask", "desatTask")
        for prio, name in zip((80, 99, 98, 97, 90, 95), self._fsw_tasks, strict=True):
            fsw.addTask(sim.CreateNewTask(name, self._dt_ns), prio)

    # ------------------------------------------------------------------------------- world
    def _add_ephemerides(self, epoch: datetime) -> None:
        """The Sun (low-precision solar elements) and a rotating Earth at the origin."""
        from Basilisk.simulation import ephemerisConverter, planetEphemeris

        sim = self.sim
        el = sun_elements(epoch)
        sun_el = planetEphemeris.ClassicElements()
        for k, v in el.items():
            setattr(sun_el, k, v)
        self.sunEphem = planetEphemeris.PlanetEphemeris()
        self.sunEphem.ModelTag = "sunEphemeris"
        self.sunEphem.setPlanetNames(planetEphemeris.StringVector(["sun"]))
        self.sunEphem.planetElements = planetEphemeris.classicElementVector([sun_el])
        # Earth: any heliocentric elements, zeroed by zeroBase; only its orientation matters.
        earth_el = planetEphemeris.ClassicElements()
        earth_el.a, earth_el.e, earth_el.i = AU_M, 0.0167, el["i"]
        earth_el.Omega, earth_el.omega, earth_el.f = 0.0, 0.0, 0.0
        self.earthEphem = planetEphemeris.PlanetEphemeris()
        self.earthEphem.ModelTag = "earthEphemeris"
        self.earthEphem.setPlanetNames(planetEphemeris.StringVector(["earth"]))
        self.earthEphem.planetElements = planetEphemeris.classicElementVector([earth_el])
        self.earthEphem.zeroBase = "earth"
        self.earthEphem.rightAscension = planetEphemeris.DoubleVector([0.0])
        self.earthEphem.declination = planetEphemeris.DoubleVector([math.pi / 2])
        self.earthEphem.lst0 = planetEphemeris.DoubleVector(
            [float(gmst_rad(seconds_since_j2000(epoch)))]
        )
        self.earthEphem.rotRate = planetEphemeris.DoubleVector([OMEGA_EARTH])
        sim.AddModelToTask("dynTask", self.sunEphem, 300)
        sim.AddModelToTask("dynTask", self.earthEphem, 299)
        self.sunMsg = self.sunEphem.planetOutMsgs[0]
        self.earthMsg = self.earthEphem.planetOutMsgs[0]

        self.ephemConv = ephemerisConverter.EphemerisConverter()
        self.ephemConv.ModelTag = "ephemConverter"
        self.ephemConv.addSpiceInputMsg(self.sunMsg)
        self.ephemConv.addSpiceInputMsg(self.earthMsg)
        sim.AddModelToTask("dynTask", self.ephemConv, 298)

    def _add_magnetic_field(self) -> None:
        """The centred dipole of :attr:`field`, turning with the Earth."""
        from Basilisk.simulation import magneticFieldCenteredDipole

        self.magField = magneticFieldCenteredDipole.MagneticFieldCenteredDipole()
        self.magField.ModelTag = "centredDipole"
        self.magField.g10, self.magField.g11, self.magField.h11 = (
            self.field.g10, self.field.g11, self.field.h11)
        self.magField.planetRadius = self.field.radius_m
        self.magField.planetPosInMsg.subscribeTo(self.earthMsg)
        self.sim.AddModelToTask("dynTask", self.magField, 297)

    # ---------------------------------------------------------------------------- dynamics
    def _add_spacecraft(self, init: InitialState) -> None:
        """The rigid hub at its initial state, Earth's gravity (point mass, J2) and navigation."""
        from Basilisk.simulation import gravityEffector, simpleNav, spacecraft
        from Basilisk.simulation.sphericalHarmonicsGravityModel import (
            SphericalHarmonicsGravityModel,
        )

        m, sim = self.mission, self.sim
        sc = spacecraft.Spacecraft()
        sc.ModelTag = "spacecraft"
        sc.hub.mHub = m.spacecraft.mass
        sc.hub.r_BcB_B = [[0.0], [0.0], [0.0]]
        self.inertia_B = np.asarray(m.spacecraft.inertia_B, dtype=float)
        sc.hub.IHubPntBc_B = self.inertia_B.tolist()
        sc.hub.r_CN_NInit = [[float(x)] for x in init.r_BN_N]
        sc.hub.v_CN_NInit = [[float(x)] for x in init.v_BN_N]
        sc.hub.sigma_BNInit = [[float(x)] for x in init.sigma_BN]
        sc.hub.omega_BN_BInit = [[float(x)] for x in init.omega_BN_B]
        self.sc = sc

        earth = gravityEffector.GravBodyData()
        earth.planetName = "earth"
        earth.mu = self.mu
        earth.radEquator = R_EARTH
        earth.isCentralBody = True
        if self.j2:
            sh = SphericalHarmonicsGravityModel()
            sh.muBody = self.mu
            sh.radEquator = R_EARTH
            sh.maxDeg = 2
            sh.cBar = [[1.0], [0.0, 0.0], [-J2_EARTH / math.sqrt(5.0), 0.0, 0.0]]
            sh.sBar = [[0.0], [0.0, 0.0], [0.0, 0.0, 0.0]]
            earth.gravityModel = sh
        earth.planetBodyInMsg.subscribeTo(self.earthMsg)
        self._earth_grav = earth
        sc.gravField.gravBodies = spacecraft.GravBodyVector([earth])
        sim.AddModelToTask("dynTask", sc, 200)

        self.nav = simpleNav.SimpleNav()
        self.nav.ModelTag = "nav"
        self.nav.scStateInMsg.subscribeTo(sc.scStateOutMsg)
        sim.AddModelToTask("dynTask", self.nav, 199)

    def _add_reaction_wheels(self, wheel_speeds: np.ndarray) -> None:
        """The mission's wheels at ``wheel_speeds`` [rad/s] (balanced; their mass is inside the
        mission's bus mass)."""
        from Basilisk.architecture import messaging
        from Basilisk.simulation import reactionWheelStateEffector
        from Basilisk.utilities import simIncludeRW

        self.rwFactory = simIncludeRW.rwFactory()
        for w, speed in zip(self.mission.reaction_wheels, wheel_speeds, strict=True):
            self.rwFactory.create(
                "custom", list(w.axis_B), Js=float(w.inertia),
                Omega=float(speed) * 60.0 / (2 * math.pi),
                Omega_max=float(w.max_speed) * 60.0 / (2 * math.pi),
                u_max=float(w.max_torque), RWModel=messaging.BalancedWheels,
            )
        self.rw = reactionWheelStateEffector.ReactionWheelStateEffector()
        self.rwFactory.addToSpacecraft("reactionWheels", self.rw, self.sc)
        # After the spacecraft (200), as BSK-RL orders them (spacecraft 2000, wheels 997): the
        # command the wheels read at tick t drives the integration over [t, t + 1].
        self.sim.AddModelToTask("dynTask", self.rw, 198)
        self.rwConfigMsg = self.rwFactory.getConfigMessage()

    def _add_disturbance_torques(self, disturbances: bool) -> None:
        """The constant body torque and, if the mission models it, the gravity gradient."""
        from Basilisk.simulation import GravityGradientEffector, extForceTorque

        m, sim, sc = self.mission, self.sim, self.sc
        self.extTorque = extForceTorque.ExtForceTorque()
        self.extTorque.ModelTag = "disturbanceTorque"
        self.extTorque.extTorquePntB_B = [[float(x)] for x in m.disturbances.constant_torque_B]
        sc.addDynamicEffector(self.extTorque)
        sim.AddModelToTask("dynTask", self.extTorque)

        if disturbances and m.disturbances.gravity_gradient:
            self.ggEff = GravityGradientEffector.GravityGradientEffector()
            self.ggEff.ModelTag = "gravityGradient"
            self.ggEff.addPlanetName("earth")
            sc.addDynamicEffector(self.ggEff)
            sim.AddModelToTask("dynTask", self.ggEff)

    def _add_magnetometer(self) -> None:
        """The field at the spacecraft and a noiseless magnetometer on the body axes (the
        body-frame field torque2Dipole reads)."""
        from Basilisk.simulation import magnetometer

        sc = self.sc
        self.magField.addSpacecraftToModel(sc.scStateOutMsg)
        self.magMsg = self.magField.envOutMsgs[0]
        self.tam = magnetometer.Magnetometer()
        self.tam.ModelTag = "magnetometer"
        self.tam.senNoiseStd = [0.0, 0.0, 0.0]
        self.tam.scaleFactor = 1.0
        self.tam.setBodyToSensorDCM(0.0, 0.0, 0.0)
        self.tam.stateInMsg.subscribeTo(sc.scStateOutMsg)
        self.tam.magInMsg.subscribeTo(self.magMsg)
        self.sim.AddModelToTask("dynTask", self.tam, 150)

    def _add_torque_rods(self) -> None:
        """The mission's magnetorquers as one ``MtbEffector`` (none when it has no rods)."""
        from Basilisk.architecture import messaging
        from Basilisk.simulation import MtbEffector

        rods = self.mission.magnetorquers
        self.rod_max = np.array([r.max_dipole for r in rods])
        self.rod_power = np.array([r.power for r in rods])
        if rods:
            cfg = messaging.MTBArrayConfigMsgPayload()
            cfg.numMTB = len(rods)
            gt = np.array([r.axis_B for r in rods]).T  # (3, M), row-major
            cfg.GtMatrix_B = [float(x) for x in gt.ravel()]
            cfg.maxMtbDipoles = [float(x) for x in self.rod_max]
            self.mtbConfigMsg = messaging.MTBArrayConfigMsg().write(cfg)
            self.mtb = MtbEffector.MtbEffector()
            self.mtb.ModelTag = "torqueRods"
            self.mtb.mtbParamsInMsg.subscribeTo(self.mtbConfigMsg)
            self.mtb.magInMsg.subscribeTo(self.magMsg)
            self.sc.addDynamicEffector(self.mtb)
            self.sim.AddModelToTask("dynTask", self.mtb)

    def _add_residual_dipole(self, disturbances: bool) -> None:
        """The bus's residual dipole, if the mission models one, as a fixed rod triad on the
        body axes with no limit to hit."""
        from Basilisk.architecture import messaging
        from Basilisk.simulation import MtbEffector

        m = self.mission
        residual = np.asarray(m.spacecraft.residual_dipole_B, dtype=float)
        if disturbances and m.disturbances.residual_dipole and np.any(residual != 0.0):
            rcfg = messaging.MTBArrayConfigMsgPayload()
            rcfg.numMTB = 3
            rcfg.GtMatrix_B = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
            rcfg.maxMtbDipoles = [1e9, 1e9, 1e9]
            self.residualConfigMsg = messaging.MTBArrayConfigMsg().write(rcfg)
            rcmd = messaging.MTBCmdMsgPayload()
            rcmd.mtbDipoleCmds = [float(x) for x in residual]
            self.residualCmdMsg = messaging.MTBCmdMsg().write(rcmd)
            self.residual = MtbEffector.MtbEffector()
            self.residual.ModelTag = "residualDipole"
            self.residual.mtbParamsInMsg.subscribeTo(self.residualConfigMsg)
            self.residual.mtbCmdInMsg.subscribeTo(self.residualCmdMsg)
            self.residual.magInMsg.subscribeTo(self.magMsg)
            self.sc.addDynamicEffector(self.residual)
            self.sim.AddModelToTask("dynTask", self.residual)

    def _add_eclipse(self) -> None:
        """The Earth's shadow on the spacecraft (conical, with penumbra)."""
        from Basilisk.simulation import eclipse

        self.eclipse = eclipse.Eclipse()
        self.eclipse.ModelTag = "eclipse"
        self.eclipse.sunInMsg.subscribeTo(self.sunMsg)
        self.eclipse.addPlanetToModel(self.earthMsg)
        self.eclipse.addSpacecraftToModel(self.sc.scStateOutMsg)
        self.sim.AddModelToTask("dynTask", self.eclipse, 190)
        self.eclipseMsg = self.eclipse.eclipseOutMsgs[0]

    # ------------------------------------------------------------------------------- power
    def _add_power(self) -> None:
        """The power bus: the solar panels, the loads and each wheel's power draw."""
        from Basilisk.simulation import simpleBattery

        self.battery = simpleBattery.SimpleBattery()
        self.battery.ModelTag = "powerBus"
        self.battery.storageCapacity = self.capacity_J
        # The bus only sums the nodes; the charge is integrated in ``run`` (efficiencies, rods).
        self.battery.storedCharge_Init = 0.5 * self.capacity_J
        self._add_solar_panels()
        self._add_loads()
        self._add_wheel_power()
        self.sim.AddModelToTask("dynTask", self.battery, 160)

    def _add_solar_panels(self) -> None:
        from Basilisk.simulation import simpleSolarPanel

        self.panels = []
        for k, p in enumerate(self.mission.solar_panels):
            panel = simpleSolarPanel.SimpleSolarPanel()
            panel.ModelTag = f"panel{k}"
            panel.setPanelParameters([float(x) for x in p.normal_B], float(p.area),
                                     float(p.efficiency))
            panel.stateInMsg.subscribeTo(self.sc.scStateOutMsg)
            panel.sunInMsg.subscribeTo(self.sunMsg)
            panel.sunEclipseInMsg.subscribeTo(self.eclipseMsg)
            self.sim.AddModelToTask("dynTask", panel, 180)
            self.battery.addPowerNodeToModel(panel.nodePowerOutMsg)
            self.panels.append(panel)

    def _add_loads(self) -> None:
        """One power sink per load of the mission (only the base load on until ``apply``)."""
        from Basilisk.simulation import simplePowerSink

        self.sinks: dict[str, object] = {}
        loads = self.mission.loads
        for name, watts in (("base", loads.base), ("adcs", loads.adcs),
                            ("payload", loads.payload), ("desat", loads.desaturation)):
            sink = simplePowerSink.SimplePowerSink()
            sink.ModelTag = f"load_{name}"
            sink.nodePowerOut = -float(watts)
            sink.powerStatus = 1 if name == "base" else 0
            self.sim.AddModelToTask("dynTask", sink, 170)
            self.battery.addPowerNodeToModel(sink.nodePowerOutMsg)
            self.sinks[name] = sink

    def _add_wheel_power(self) -> None:
        """Each wheel's base power plus its motoring power (braking returns nothing)."""
        from Basilisk.simulation import ReactionWheelPower

        self.rwPower = []
        for k, w in enumerate(self.mission.reaction_wheels):
            rwp = ReactionWheelPower.ReactionWheelPower()
            rwp.ModelTag = f"rwPower{k}"
            rwp.basePowerNeed = float(w.base_power)
            rwp.elecToMechEfficiency = float(w.efficiency)
            rwp.mechToElecEfficiency = 0.0
            rwp.rwStateInMsg.subscribeTo(self.rw.rwOutMsgs[k])
            self.sim.AddModelToTask("dynTask", rwp, 170)
            self.battery.addPowerNodeToModel(rwp.nodePowerOutMsg)
            self.rwPower.append(rwp)

    # ------------------------------------------------------------------------------- fsw
    def _add_command_gateways(self) -> None:
        """The messages between the flight software and the actuators, zeroed on every action
        change (see the module docstring), and the vehicle configuration."""
        messaging = self._messaging
        self.attGuidMsg = messaging.AttGuidMsg_C()
        self.attRefMsg = messaging.AttRefMsg_C()
        self.rwCmdMsg = messaging.ArrayMotorTorqueMsg_C()
        self.mtbCmdMsg = messaging.MTBCmdMsg_C()
        self._zero_gateways()  # a C message read before its first write is undefined
        self.rw.rwMotorCmdInMsg.subscribeTo(self.rwCmdMsg)
        if self.mission.magnetorquers:
            self.mtb.mtbCmdInMsg.subscribeTo(self.mtbCmdMsg)

        vc = messaging.VehicleConfigMsgPayload()
        vc.ISCPntB_B = [float(x) for x in self.inertia_B.ravel()]
        self.vcMsg = messaging.VehicleConfigMsg().write(vc)

    def _add_attitude_control(self) -> None:
        """MRP feedback (integral off) and its mapping to wheel torques."""
        from Basilisk.fswAlgorithms import mrpFeedback, rwMotorTorque

        m, sim, messaging = self.mission, self.sim, self._messaging
        self.mrp = mrpFeedback.mrpFeedback()
        self.mrp.ModelTag = "mrpFeedback"
        self.mrp.guidInMsg.subscribeTo(self.attGuidMsg)
        self.mrp.vehConfigInMsg.subscribeTo(self.vcMsg)
        self.mrp.K = float(m.control.K)
        self.mrp.P = float(m.control.P)
        self.mrp.Ki = -1.0  # integral term off
        self.mrp.integralLimit = 0.0
        self.rwMotor = rwMotorTorque.rwMotorTorque()
        self.rwMotor.ModelTag = "rwMotorTorque"
        self.rwMotor.rwParamsInMsg.subscribeTo(self.rwConfigMsg)
        self.rwMotor.vehControlInMsg.subscribeTo(self.mrp.cmdTorqueOutMsg)
        self.rwMotor.controlAxes_B = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
        messaging.ArrayMotorTorqueMsg_C_addAuthor(self.rwMotor.rwMotorTorqueOutMsg, self.rwCmdMsg)
        sim.AddModelToTask("controlTask", self.mrp, 10)
        sim.AddModelToTask("controlTask", self.rwMotor, 9)

    def _add_guidance(self) -> None:
        """Sun pointing, nadir (Hill frame), inertial hold and the tracking error the last two
        feed, each writing the guidance gateway."""
        from Basilisk.fswAlgorithms import attTrackingError, hillPoint, inertial3D, locationPointing

        sim, messaging = self.sim, self._messaging
        sun_idx, earth_idx = 0, 1
        self.sunPoint = locationPointing.locationPointing()
        self.sunPoint.ModelTag = "sunPoint"
        self.sunPoint.pHat_B = [0.0, 0.0, 1.0]
        self.sunPoint.scAttInMsg.subscribeTo(self.nav.attOutMsg)
        self.sunPoint.scTransInMsg.subscribeTo(self.nav.transOutMsg)
        self.sunPoint.celBodyInMsg.subscribeTo(self.ephemConv.ephemOutMsgs[sun_idx])
        self.sunPoint.useBoresightRateDamping = 1
        messaging.AttGuidMsg_C_addAuthor(self.sunPoint.attGuidOutMsg, self.attGuidMsg)
        sim.AddModelToTask("sunPointTask", self.sunPoint, 10)

        self.hill = hillPoint.hillPoint()
        self.hill.ModelTag = "hillPoint"
        self.hill.transNavInMsg.subscribeTo(self.nav.transOutMsg)
        self.hill.celBodyInMsg.subscribeTo(self.ephemConv.ephemOutMsgs[earth_idx])
        messaging.AttRefMsg_C_addAuthor(self.hill.attRefOutMsg, self.attRefMsg)
        sim.AddModelToTask("nadirPointTask", self.hill, 10)

        self.inertial = inertial3D.inertial3D()
        self.inertial.ModelTag = "inertialHold"
        messaging.AttRefMsg_C_addAuthor(self.inertial.attRefOutMsg, self.attRefMsg)
        sim.AddModelToTask("inertialTask", self.inertial, 10)

        self.tracking = attTrackingError.attTrackingError()
        self.tracking.ModelTag = "trackingError"
        self.tracking.attNavInMsg.subscribeTo(self.nav.attOutMsg)
        self.tracking.attRefInMsg.subscribeTo(self.attRefMsg)
        messaging.AttGuidMsg_C_addAuthor(self.tracking.attGuidOutMsg, self.attGuidMsg)
        sim.AddModelToTask("trackingTask", self.tracking, 10)

    def _add_momentum_dumping(self) -> None:
        """``tau = -k h`` from the wheel speeds, turned into rod dipoles through the measured
        field (none when the mission has no rods)."""
        from Basilisk.fswAlgorithms import (
            dipoleMapping,
            mtbMomentumManagementSimple,
            torque2Dipole,
        )
        from Basilisk.fswAlgorithms import tamComm as tamCommModule

        m, sim, messaging = self.mission, self.sim, self._messaging
        if not m.magnetorquers:
            return
        self.tamComm = tamCommModule.tamComm()
        self.tamComm.ModelTag = "tamComm"
        self.tamComm.dcm_BS = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
        self.tamComm.tamInMsg.subscribeTo(self.tam.tamDataOutMsg)
        self.momentum = mtbMomentumManagementSimple.mtbMomentumManagementSimple()
        self.momentum.ModelTag = "momentumManagement"
        self.momentum.Kp = float(m.control.desat_gain)
        self.momentum.rwParamsInMsg.subscribeTo(self.rwConfigMsg)
        self.momentum.rwSpeedsInMsg.subscribeTo(self.rw.rwSpeedOutMsg)
        self.torque2dipole = torque2Dipole.torque2Dipole()
        self.torque2dipole.ModelTag = "torque2Dipole"
        self.torque2dipole.tauRequestInMsg.subscribeTo(self.momentum.tauMtbRequestOutMsg)
        self.torque2dipole.tamSensorBodyInMsg.subscribeTo(self.tamComm.tamOutMsg)
        self.dipoleMap = dipoleMapping.dipoleMapping()
        self.dipoleMap.ModelTag = "dipoleMapping"
        rods = np.array([r.axis_B for r in m.magnetorquers])  # (M, 3)
        steering = np.linalg.pinv(rods.T)  # (M, 3): body dipole -> rod dipoles
        self.dipoleMap.steeringMatrix = [float(x) for x in steering.ravel()]
        self.dipoleMap.dipoleRequestBodyInMsg.subscribeTo(
            self.torque2dipole.dipoleRequestOutMsg)
        self.dipoleMap.mtbArrayConfigParamsInMsg.subscribeTo(self.mtbConfigMsg)
        messaging.MTBCmdMsg_C_addAuthor(self.dipoleMap.dipoleRequestMtbOutMsg, self.mtbCmdMsg)
        for k, mod in enumerate((self.tamComm, self.momentum, self.torque2dipole,
                                 self.dipoleMap)):
            sim.AddModelToTask("desatTask", mod, 20 - k)

    def _add_recorders(self) -> None:
        """Recorders sampled at every step, read and cleared after each ``run``."""
        self.rec_rw = self.rw.rwSpeedOutMsg.recorder()
        self.rec_sc = self.sc.scStateOutMsg.recorder()
        self.rec_bus = self.battery.batPowerOutMsg.recorder()
        self.rec_mtb = self.mtbCmdMsg.recorder() if self.mission.magnetorquers else None
        self.rec_ecl = self.eclipseMsg.recorder()
        for rec in self._recorders:
            self.sim.AddModelToTask("dynTask", rec)

    # ------------------------------------------------------------------------------- actions
    def _zero_gateways(self) -> None:
        msg = self._messaging
        self.attGuidMsg.write(msg.AttGuidMsgPayload())
        self.attRefMsg.write(msg.AttRefMsgPayload())
        self.rwCmdMsg.write(msg.ArrayMotorTorqueMsgPayload())
        self.mtbCmdMsg.write(msg.MTBCmdMsgPayload())

    def apply(self, action: int) -> None:
        """Set up ``mission.actions[action]`` (does nothing if it is already running)."""
        if action == self.action:
            return
        m, sim = self.mission, self.sim
        a = m.actions[action]
        for name in self._fsw_tasks:
            sim.disableTask(name)
        self._zero_gateways()
        for name in ("adcs", "payload", "desat"):
            self.sinks[name].powerStatus = 0
        self.action = action
        if a.kind == "drift":
            return
        self.sinks["adcs"].powerStatus = 1
        if a.kind == "payload":
            self.sinks["payload"].powerStatus = 1
        t = self.t_ns
        pointing = a.resolved_pointing
        if pointing == "sun":
            names = [p.name for p in m.solar_panels]
            gains = [p.area * p.efficiency for p in m.solar_panels]
            panel = m.solar_panels[names.index(a.panel) if a.panel else int(np.argmax(gains))]
            self.sunPoint.pHat_B = [float(x) for x in panel.normal_B]
            self.sunPoint.Reset(t)
            sim.enableTask("sunPointTask")
        elif pointing == "nadir":
            self.tracking.sigma_R0R = [float(x) for x in dcm_to_mrp(_BODY_IN_HILL.T)]
            self.hill.Reset(t)
            self.tracking.Reset(t)
            sim.enableTask("nadirPointTask")
            sim.enableTask("trackingTask")
        elif pointing == "inertial":
            self.tracking.sigma_R0R = [0.0, 0.0, 0.0]
            self.inertial.sigma_R0N = [float(x) for x in self.sigma_BN]
            self.inertial.Reset(t)
            self.tracking.Reset(t)
            sim.enableTask("inertialTask")
            sim.enableTask("trackingTask")
        self.mrp.Reset(t)
        sim.enableTask("controlTask")
        if a.kind == "desaturate":
            self.sinks["desat"].powerStatus = 1
            if m.magnetorquers:
                self.momentum.Reset(t)
                sim.enableTask("desatTask")

    # ------------------------------------------------------------------------------- running
    def run(self, duration_s: float) -> Interval:
        """Advance ``duration_s`` under the current action; samples at every step."""
        from Basilisk.utilities import macros

        self.t_ns += macros.sec2nano(duration_s)
        self.sim.ConfigureStopTime(self.t_ns)
        self.sim.ExecuteSimulation()
        net = np.asarray(self.rec_bus.currentNetPower, dtype=float)
        times = np.asarray(self.rec_bus.times(), dtype=np.int64)
        # The recorders hold every tick since the last clear: (start, end] of this run.
        keep = times > self.t_ns - macros.sec2nano(duration_s)
        net = net[keep]
        wheels = np.asarray(self.rec_rw.wheelSpeeds, dtype=float)[keep][:, : len(
            self.mission.reaction_wheels)]
        r = np.asarray(self.rec_sc.r_BN_N, dtype=float)[keep]
        rod_W = np.zeros(len(net))
        if self.rec_mtb is not None and len(self.rod_max):
            dip = np.asarray(self.rec_mtb.mtbDipoleCmds, dtype=float)[keep][:, : len(self.rod_max)]
            rod_W = np.sum(np.abs(dip) / self.rod_max * self.rod_power, axis=1)
        net = net - rod_W
        charges = np.empty(len(net))
        q = self.charge_J
        b = self.mission.battery
        taper = (np.asarray(b.soc_curve, dtype=float), np.asarray(b.ocv_curve, dtype=float),
                 float(b.internal_resistance), b.charge_voltage_V, b.charge_current_A)
        delivered = 0.0
        for k, p in enumerate(net):
            if p > 0.0:  # CC-CV: the battery takes no more than its charger lets through
                p = min(p, float(charge_acceptance_W(q, self.capacity_J, self.dt_s, self.eta_c,
                                                     *taper)))
            q0, q = q, q + (p * self.eta_c if p > 0.0 else p / self.eta_d) * self.dt_s
            q = min(max(q, 0.0), self.capacity_J)
            charges[k] = q
            full = q >= self.capacity_J and p > 0.0
            delivered = (q - q0) / (self.dt_s * self.eta_c) if full else float(p)
        self.charge_J = q
        self.battery_power_W = delivered
        out = Interval(
            t_s=times[keep] * 1e-9,
            wheel_speeds=wheels,
            radius_m=np.linalg.norm(r, axis=1),
            r_BN_N=r,
            shadow_factor=np.asarray(self.rec_ecl.shadowFactor, dtype=float)[keep],
            charge_J=charges,
            battery_power_W=delivered,
            magnetorquer_energy_J=float(np.sum(rod_W) * self.dt_s),
        )
        for rec in self._recorders:
            rec.clear()
        return out

    # ------------------------------------------------------------------------------- reading
    @property
    def _recorders(self) -> list:
        recs = (self.rec_rw, self.rec_sc, self.rec_bus, self.rec_mtb, self.rec_ecl)
        return [rec for rec in recs if rec is not None]

    @property
    def sim_time_s(self) -> float:
        return self.t_ns * 1e-9

    @property
    def sigma_BN(self) -> np.ndarray:
        return np.asarray(self.sc.scStateOutMsg.read().sigma_BN, dtype=float)

    def read(self) -> dict[str, np.ndarray | float]:
        """The current state (SI): position, velocity, attitude, rates, wheels, Sun, field."""
        s = self.sc.scStateOutMsg.read()
        sigma = np.asarray(s.sigma_BN, dtype=float)
        r = np.asarray(s.r_BN_N, dtype=float)
        sun = np.asarray(self.sunMsg.read().PositionVector, dtype=float)
        rel = sun - r
        dist = float(np.linalg.norm(rel))
        return {
            "r_BN_N": r,
            "v_BN_N": np.asarray(s.v_BN_N, dtype=float),
            "sigma_BN": sigma,
            "BN": mrp_to_dcm(sigma),
            "omega_BN_B": np.asarray(s.omega_BN_B, dtype=float),
            "wheel_speeds": np.asarray(self.rw.rwSpeedOutMsg.read().wheelSpeeds, dtype=float)[
                : len(self.mission.reaction_wheels)],
            "sun_N": rel / dist,
            "solar_flux_W_m2": SOLAR_FLUX_1AU * (AU_M / dist) ** 2,
            "shadow_factor": float(self.eclipseMsg.read().shadowFactor),
            "B_N": np.asarray(self.magMsg.read().magField_N, dtype=float),
            "panel_power_W": float(sum(p.nodePowerOutMsg.read().netPower for p in self.panels)),
            "battery_charge_J": self.charge_J,
            "battery_power_W": self.battery_power_W,
            "wheel_torque_cmd": np.asarray(self.rwCmdMsg.read().motorTorque, dtype=float)[
                : len(self.mission.reaction_wheels)],
        }
