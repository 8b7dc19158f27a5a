"""CC-CV charging on every native engine: the battery's voltage stays within the charger's limit,
its current tapers near full, what it stores is what it took in times the efficiency, and the
compiled kernels agree with the numpy paths they mirror."""

from __future__ import annotations

import numpy as np
import pytest

from schemas.loader import load_mission
from twin.core import TwinCore
from twin.physics.battery import terminal_current_A

#: lime with a charger below the cell's top (8.3 V against 8.4 V) and a 1.2 A CC phase.
TAPER = ["battery.charge_voltage=8.3 V", "battery.charge_current=1.2 A",
         "battery.initial_charge={low: 0.5, high: 0.6}"]
#: (fidelity, compiled)
ENGINES = [("fast", True), ("fast", False), ("high", True), ("high", False)]


def _core(request, fidelity: str, kernel: bool, n: int, extra=()) -> TwinCore:
    if kernel:
        pytest.importorskip("numba")
    mission = load_mission(request.config.rootpath / "missions" / "lime.yaml",
                           [*TAPER, f"twin.fidelity={fidelity}", *extra])
    core = TwinCore(mission, n, 5 * 86400.0)
    core.engine.use_kernel = kernel
    for i in range(n):
        core.seed(i, 300 + i)
    core.reset(np.arange(n))
    return core


def _terminal(core: TwinCore) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each copy's current [A], terminal voltage [V] and open-circuit voltage [V] now."""
    b, s = core.mission.battery, core.engine.state
    ocv = np.interp(s.charge_J / b.capacity, b.soc_curve, b.ocv_curve)
    amps, volts = terminal_current_A(s.battery_power_W, ocv, b.internal_resistance, b.charge_voltage_V,
                              b.charge_current_A)
    return amps, volts, ocv


@pytest.mark.parametrize(("fidelity", "kernel"), ENGINES)
def test_voltage_stays_within_the_limit_over_a_long_charge(request, fidelity, kernel):
    """Charge held from 50-60 % through many sunlit passes: never above 8.3 V, and the battery
    ends near the charge fraction where the open-circuit voltage reaches it."""
    n = 3
    core = _core(request, fidelity, kernel, n)
    b = core.mission.battery
    charge = [a.name for a in core.mission.actions].index("charge")
    hours = 16.0 if (kernel or fidelity == "fast") else 1.0
    steps = int(hours * 3600.0 / core.engine.interval_s)
    if not (kernel or fidelity == "fast"):  # the numpy high fidelity: start near the taper
        core.engine.state.charge_J[:] = 0.9 * b.capacity
    top = np.zeros(n)
    cc = cv = 0
    for _ in range(steps):
        core.engine.advance(np.full(n, charge))
        amps, volts, ocv = _terminal(core)
        assert np.all(volts <= b.charge_voltage_V + 1e-9), volts.max()
        assert np.all(ocv <= b.charge_voltage_V + 1e-9)
        watts = core.engine.state.battery_power_W
        up = watts > 0
        # the engine's own accepted power: at most V_cv * I_cc at the terminals
        assert np.all(watts <= b.charge_voltage_V * b.charge_current_A * (1 + 1e-12)), watts.max()
        # charging: the CC-CV law, I = min(I_cc, (V_cv - OCV) / R)
        law = np.minimum(b.charge_current_A, (b.charge_voltage_V - ocv) / b.internal_resistance)
        assert np.all(amps[up] <= law[up] + 1e-9)
        # (the step-average power read at the step's end, a higher OCV: a few % below I_cc)
        cc += int(np.sum(up & (amps > 0.95 * b.charge_current_A)))
        cv += int(np.sum(up & (amps < 0.5 * b.charge_current_A) & (law < 0.5 * b.charge_current_A)))
        top = np.maximum(top, core.engine.state.charge_J / b.capacity)
    assert np.all(top <= b.full_charge_fraction + 1e-12)
    assert np.all(top > b.full_charge_fraction - 1e-3), top
    assert cv > 0  # the current tapered near full
    if fidelity == "fast" or kernel:
        assert cc > 0  # and ran at the charger's limit before


@pytest.mark.parametrize("kernel", [True, False])
def test_stored_energy_is_the_accepted_power_times_eta(request, kernel):
    """One fast substep per interval: the charge gained is the recorded power * eta * dt (the
    high fidelity's 1 s steps run the same battery block; its kernel parity is below)."""
    core = _core(request, "fast", kernel, 4, ["twin.integrator_step=300 s"])
    b, s = core.mission.battery, core.engine.state
    charge = [a.name for a in core.mission.actions].index("charge")
    s.charge_J[:] = np.array([0.5, 0.9, 0.97, 0.995]) * b.capacity
    for _ in range(40):
        q0 = s.charge_J.copy()
        core.engine.advance(np.full(4, charge))
        gained = s.charge_J - q0
        up = s.battery_power_W > 0
        np.testing.assert_allclose(gained[up], s.battery_power_W[up] * b.charge_efficiency
                                   * core.engine.interval_s, rtol=1e-9)


@pytest.mark.parametrize("fidelity", ["fast", "high"])
def test_kernel_matches_the_numpy_path_in_the_taper(request, fidelity):
    pytest.importorskip("numba")
    n = 8
    kernel, ref = _core(request, fidelity, True, n), _core(request, fidelity, False, n)
    b = ref.mission.battery
    start = np.linspace(0.85, 0.999, n) * b.capacity
    rng = np.random.default_rng(5)
    fields = ("BN", "hold_BN", "omega_B", "wheel_speeds", "charge_J", "battery_power_W", "t_s")
    for k in range(6):
        for name in fields:
            getattr(kernel.engine.state, name)[...] = getattr(ref.engine.state, name)
        if k == 0:
            kernel.engine.state.charge_J[:] = ref.engine.state.charge_J[:] = start
        action = rng.integers(0, len(ref.mission.actions), n)
        kernel.engine.advance(action)
        ref.engine.advance(action)
        for name in ("charge_J", "battery_power_W"):
            k_v, p_v = getattr(kernel.engine.state, name), getattr(ref.engine.state, name)
            scale = float(np.max(np.abs(p_v)))
            assert float(np.max(np.abs(k_v - p_v))) <= 1e-11 * scale, name


def test_basilisk_engine_tapers_too(request):
    """The Basilisk engine integrates the battery from the power bus with the same rule."""
    pytest.importorskip("Basilisk")
    mission = load_mission(request.config.rootpath / "missions" / "lime.yaml", [
        "battery.charge_voltage=8.3 V", "battery.charge_current=1.2 A",
        "battery.initial_charge={low: 0.9, high: 0.9}", "twin.engine=basilisk"])
    b = mission.battery
    core = TwinCore(mission, 1, 5 * 86400.0)
    core.seed(0, 301)
    core.reset(np.arange(1))
    charge = [a.name for a in mission.actions].index("charge")
    top = 0.0
    for _ in range(int(2 * 3600.0 / core.engine.interval_s)):
        core.engine.advance(np.full(1, charge))
        amps, volts, ocv = _terminal(core)
        assert volts[0] <= b.charge_voltage_V + 1e-9
        assert core.engine.state.battery_power_W[0] <= b.charge_voltage_V * b.charge_current_A + 1e-9
        top = max(top, float(core.engine.state.charge_J[0] / b.capacity))
    assert b.full_charge_fraction - 1e-3 < top <= b.full_charge_fraction + 1e-12
