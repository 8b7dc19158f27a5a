"""The rule-based policy runs a payload only with margin: battery above ``min_battery``, and
in eclipse only with the longest eclipse's energy to spare (or never, or always, as declared)."""

from __future__ import annotations

import numpy as np
import pytest

from schemas.errors import ConfigError
from schemas.loader import load_mission
from tests.conftest import MISSIONS
from twin.baselines import longest_eclipse_s, rule_based_policy
from twin.core import TwinCore


def _idle_state(mission):
    """Wheels still, battery full enough not to charge: the rule's idle choice is exposed."""
    core = TwinCore(mission, 1, 86400.0)
    core.seed(0, 0)
    core.reset(np.arange(1))
    s, plant = core.engine.state, core.plant
    s.omega_B[:] = 0.0
    s.wheel_speeds[:] = 0.0
    s.action[:] = -1
    return s, plant


def _choice(mission, charge: float, sunlit: bool) -> str:
    s, plant = _idle_state(mission)
    s.charge_J[:] = charge * plant.capacity_J
    s.sunlit[:] = 1.0 if sunlit else 0.0
    return mission.actions[int(rule_based_policy(mission).act_batch(s, plant)[0])].name


@pytest.fixture(scope="module")
def sixu():
    return load_mission(MISSIONS / "sixu.yaml")


def test_payload_needs_the_battery_margin(sixu):
    # sixu charges below 85 % when sunlit, so its idle choice shows in eclipse or above it.
    assert _choice(sixu, 0.95, sunlit=True) == "image"
    assert _choice(sixu, 0.55, sunlit=False) == "drift"  # below min_battery 0.6


def test_in_eclipse_the_reserve_decides(sixu):
    mission = sixu
    capacity = float(mission.battery.capacity)
    loads = mission.loads
    draw = float(loads.base + loads.adcs + loads.payload)
    reserve = draw * longest_eclipse_s(mission) / mission.battery.discharge_efficiency / capacity
    assert 0.0 < reserve < 0.4
    assert _choice(mission, 0.6 + reserve + 0.02, sunlit=False) == "image"
    assert _choice(mission, 0.6 + reserve - 0.02, sunlit=False) == "drift"


def test_declared_margins_are_obeyed():
    never = load_mission(MISSIONS / "sixu.yaml", ["actions.3.margin={min_battery: 0.3, in_eclipse: never}"])
    assert _choice(never, 0.99, sunlit=False) == "drift"
    always = load_mission(MISSIONS / "sixu.yaml", ["actions.3.margin={min_battery: 0.3, in_eclipse: always}"])
    assert _choice(always, 0.35, sunlit=False) == "image"


def test_a_margin_on_a_non_payload_action_is_refused():
    with pytest.raises(ConfigError, match="margin applies to payload actions"):
        load_mission(MISSIONS / "sixu.yaml", ["actions.0.margin={min_battery: 0.3}"])


def test_longest_eclipse_of_a_500_km_orbit():
    lime = load_mission(MISSIONS / "lime.yaml")
    # Cylindrical shadow at 500 km: 37.8 % of a 94.6 min orbit.
    assert longest_eclipse_s(lime) == pytest.approx(0.3785 * lime.orbit.period_s, rel=0.01)
