"""The pump verdict from the vehicle's own state, between controller ticks: a drone that is
disarmed, out of GUIDED (a failsafe RTL or LAND), not past its take-off, or below
vehicles.min_spray_alt_m gets its pump turned off; "link quiet: pump off" is said once per cut
however long the pump-off goes unanswered; a drone far from the field is refused before it arms
and, in flight, told to hold and RTL."""

from __future__ import annotations

import asyncio
import math
import time

import pytest

from cropduster.config import load_mission
from cropduster.errors import ConfigError
from cropduster.service.lifecycle import Service
from cropduster.service.options import ServiceConfig
from tests.service_helpers import FakeLink, write_mission

# (armed, mode, past its take-off, height above home m) -> the rule that cuts the pump
CASES = [
    ((True, "GUIDED", True, 4.0), ""),
    ((False, "GUIDED", True, 4.0), "disarmed"),  # on the ground after a failsafe LAND
    ((True, "LAND", True, 4.0), "not_guided"),
    ((True, "RTL", True, 4.0), "not_guided"),
    ((True, "LOITER", True, 4.0), "not_guided"),  # a pilot took it over
    ((True, "GUIDED", False, 4.0), "not_airborne"),
    ((True, "GUIDED", True, 0.9), "below_min_spray_alt"),  # vehicles.min_spray_alt_m = 1 m
]


def _service(tmp_path, links) -> Service:
    mission = load_mission(write_mission(tmp_path))
    return Service(
        ServiceConfig(mission=mission, vehicles=("a", "b", "c", "d"), out=tmp_path / "run"), links=links
    )


@pytest.mark.parametrize(("state", "rule"), CASES)
def test_the_watchdog_cuts_the_pump_by_the_vehicles_own_state(tmp_path, state, rule):
    links = [FakeLink(k + 1) for k in range(4)]

    async def main() -> Service:
        svc = _service(tmp_path, links)
        await svc.connect()
        d = svc.drones[0]
        s = d.link.state
        s.x_m, s.y_m = 60.0, 20.0  # mid-field: the field's gate allows it
        s.armed, s.mode, d.link.flying, s.alt_m = state
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        tasks = [loop.create_task(d.pump()), loop.create_task(svc.watchdog.watch([d], 0.01, stop))]
        d.ready = True
        d.set_rate(0.5)
        await asyncio.sleep(0.1)
        stop.set()
        await d.stop_pump(1.0)
        await asyncio.wait(tasks)
        svc.run.close()
        return svc

    svc = asyncio.run(main())
    d = svc.drones[0]
    assert svc.watchdog.gate_reason(d) == rule
    assert svc.watchdog.may_spray(d) is (not rule)
    if rule:
        assert links[0].sent[-1] == 0.0, links[0].sent
        assert any(f"spray gate between ticks ({rule})" in w for _, w in links[0].events), links[0].events
    else:
        assert links[0].sent == [0.5], links[0].sent


class _CutLink(FakeLink):
    """A link cut both ways: no telemetry while ``cut``, and no pump command is answered."""

    async def set_spray(self, rate: float) -> None:
        """Sent, never acknowledged (cancelled by the next pump command)."""
        self.sent.append(rate)
        await asyncio.Event().wait()


def test_link_quiet_is_said_once_per_cut(tmp_path):
    links = [_CutLink(1), FakeLink(2), FakeLink(3), FakeLink(4)]

    async def main() -> list[str]:
        svc = _service(tmp_path, links)
        await svc.connect()
        d = svc.drones[0]
        d.link.state.x_m, d.link.state.y_m = 60.0, 20.0
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        tasks = [loop.create_task(d.pump()), loop.create_task(svc.watchdog.watch([d], 0.005, stop))]
        d.ready = True
        d.set_rate(0.5)
        await asyncio.sleep(0.02)
        for _ in range(2):  # two cuts of 40 watchdog periods each, the link back between them
            d.link.state.last_telemetry_wall = time.monotonic() - 60.0
            await asyncio.sleep(0.2)
            d.link.state.last_telemetry_wall = math.inf
            await asyncio.sleep(0.05)
        stop.set()
        await d.stop_pump(0.1)
        for t in tasks:
            t.cancel()
        await asyncio.wait(tasks)
        svc.run.close()
        return [w for _, w in d.link.events]

    events = asyncio.run(main())
    assert events.count("link quiet: pump off") == 2, events


def test_a_drone_far_from_the_field_is_refused_before_it_arms_and_sent_home_in_flight(tmp_path):
    links = [FakeLink(k + 1) for k in range(4)]

    async def main() -> tuple[str, list]:
        svc = _service(tmp_path, links)
        await svc.connect()
        for d in svc.drones:
            d.link.state.x_m, d.link.state.y_m = 60.0, 20.0
        svc.drones[2].link.state.y_m = 90.0 + 400.0  # 400 m north of the field
        with pytest.raises(ConfigError) as info:
            svc.at_field.check_start(svc.drones)
        for d in svc.drones:
            d.ready = True
        ivs = svc.at_field.strays(svc.drones)
        d = svc.drones[2]
        assert d.busy and d.link.state.spray_rate == 0.0
        await asyncio.wait([d.action])
        svc.run.close()
        return str(info.value), ivs

    err, ivs = asyncio.run(main())
    assert err.startswith("vehicle 3 position = '400 m from the field'"), err
    assert "max_start_distance_m = 300 m" in err and "field.origin" in err, err
    assert [(iv["rule"], iv["vehicle"]) for iv in ivs] == [("too_far", 2)]
    assert links[2].sent[-2:] == [0.0, "rtl"], links[2].sent  # pump off, then RTL
    assert all(link.sent == [] for k, link in enumerate(links) if k != 2)
