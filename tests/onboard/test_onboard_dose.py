"""The pump guard's dose per metre (CDG_DOSE_SPD) run by the emulator's Lua host against a fake
vehicle with a mission: in AUTO the pump is the mission's last DO_SET_SERVO before the current
NAV item scaled by ground speed / CDG_DOSE_SPD (at most SERVOn_MAX), every safety condition still
forces it off, nothing changes with CDG_DOSE_SPD 0 or in GUIDED, and a long mission stays far
below the instruction budget."""

from __future__ import annotations

import pytest

from cropduster.config import load_mission
from cropduster.onboard.config import mission_guard_config
from cropduster_sim.scripting import ScriptHost
from tests.onboard.test_onboard_guard import AUTO, GUIDED, ROOT, RTL, FakeVehicle, prepared

SERVO, OFF = 9, 1000
DO_SET_SERVO, WAYPOINT, TAKEOFF = 183, 16, 22


class MissionVehicle(FakeVehicle):
    """The fake vehicle with a stored mission (item 0 home) and the NAV item AUTO flies."""

    def __init__(self, origin) -> None:
        super().__init__(origin)
        self.items: list[tuple[int, float, float]] = [(WAYPOINT, 0.0, 0.0)]  # (command, p1, p2)
        self.nav = 0
        self.params["SERVO9_MAX"] = 1900.0

    def mission_count(self) -> int:
        return len(self.items)

    def mission_nav_index(self) -> int:
        return self.nav

    def mission_item(self, index: int):
        if not 0 <= index < len(self.items):
            return None
        c, p1, p2 = self.items[index]
        return (index, 0 if c == DO_SET_SERVO else 3, c, int(index == self.nav), p1, p2, 0.0, 0.0, 0, 0, 4.0)


def servo(pwm: int) -> tuple[int, float, float]:
    return (DO_SET_SERVO, float(SERVO), float(pwm))


@pytest.fixture(scope="module")
def demo():
    return load_mission(ROOT / "missions" / "demo-field.toml")


@pytest.fixture
def flying(demo, monkeypatch):
    """The guard configured for the demo field on a MissionVehicle, in AUTO, all well."""
    monkeypatch.setattr("tests.onboard.test_onboard_guard.FakeVehicle", MissionVehicle)
    cfg = mission_guard_config(demo)
    v, host = prepared(cfg, demo.field.origin)
    assert isinstance(v, MissionVehicle)
    v.mode = AUTO
    v.items += [servo(OFF), (TAKEOFF, 0, 0), servo(1500), (WAYPOINT, 0, 0), (WAYPOINT, 0, 0)]
    v.items += [servo(1200)] + [(WAYPOINT, 0, 0)] * 40 + [servo(OFF), (WAYPOINT, 0, 0)]
    return v, host


def pump(v: MissionVehicle) -> int | None:
    """The PWM the guard holds on the pump output now (None: no override in force)."""
    return v.overrides.active(SERVO, v.t_ms)


def at(v: MissionVehicle, host: ScriptHost, nav: int, speed: float, ms: int = 300) -> int | None:
    v.nav, v.vel = nav, (0.0, speed, 0.0)
    v.xy = (100.0, 75.0)
    v.advance(host, ms)
    return pump(v)


def test_the_pump_follows_ground_speed_per_metre(flying):
    v, host = flying
    v.params["CDG_DOSE_SPD"] = 2.0
    assert at(v, host, 2, 1.0) == OFF  # taking off: the pump commanded off
    assert at(v, host, 4, 2.0) == 1500  # at the reference speed: as commanded
    assert at(v, host, 4, 1.0) == 1250  # half the speed: half the flow above off
    assert at(v, host, 4, 0.5) == 1125
    assert at(v, host, 4, 0.0) == OFF  # hovering: nothing
    assert at(v, host, 4, 5.0) == 1900  # never past SERVO9_MAX
    assert at(v, host, 5, 1.0) == 1250  # a NAV item with no DO_SET_SERVO before it keeps it
    assert at(v, host, 7, 1.0) == 1100  # 1200 at half speed
    assert at(v, host, 30, 1.0) == 1100  # far on, the command found without a full search
    assert at(v, host, 48, 1.0) == OFF  # the pump-off item
    assert at(v, host, 4, 1.0) == 1250  # back (a jump, a restart): searched again


def test_safety_conditions_win_over_the_dose(flying):
    v, host = flying
    v.params["CDG_DOSE_SPD"] = 2.0
    assert at(v, host, 4, 2.0) == 1500
    v.planner_alive = False
    assert at(v, host, 4, 2.0, ms=2000) == OFF  # heartbeat
    v.planner_alive = True
    assert at(v, host, 4, 2.0, ms=1200) == 1500
    assert at(v, host, 4, 7.9) == 1900
    assert at(v, host, 4, 8.5) == OFF  # fast (MAX_SPD 8 m/s)
    v.alt_m = 1.0
    assert at(v, host, 4, 2.0) == OFF  # low
    v.alt_m = 4.0
    v.mode = RTL
    assert at(v, host, 4, 2.0) == OFF  # mode


def test_no_dose_speed_or_guided_leaves_the_pump_alone(flying):
    v, host = flying
    v.params["CDG_DOSE_SPD"] = 0.0
    assert at(v, host, 4, 1.0) is None  # as before: no override while all is well
    v.params["CDG_DOSE_SPD"] = 2.0
    v.mode = GUIDED
    assert at(v, host, 4, 1.0) is None
    v.mode = AUTO
    v.items = v.items[:1] + [(TAKEOFF, 0, 0), (WAYPOINT, 0, 0)]  # a mission without the pump
    assert at(v, host, 2, 1.0) is None


def test_a_long_mission_stays_far_below_the_instruction_budget(flying):
    v, host = flying
    v.params["CDG_DOSE_SPD"] = 2.0
    v.items = v.items[:1] + [servo(1400)] + [(WAYPOINT, 0, 0)] * 600
    for nav in (600, 2, 300, 599):  # each a search back through hundreds of items
        at(v, host, nav, 1.0, ms=6000)
        assert pump(v) == 1200
    guard = host.scripts[0]
    print(f"heaviest run: {guard.max_instructions} of 10000 instructions")
    assert guard.max_instructions < 5000
