"""The service's spray gate between controller ticks: a pump is turned off by the watchdog when
the drone's measured position, or where its measured velocity takes it within the look-ahead,
is where the controller's SprayGate forbids spraying (a late tick must not leave it on), the
footprint judged grown by the gate's lead for real drones."""

from __future__ import annotations

import asyncio

import pytest

from cropduster.config import load_mission
from cropduster.service.lifecycle import Service
from cropduster.service.options import ServiceConfig
from cropduster.service.watchdog import GATE_LOOKAHEAD_S
from tests.service_helpers import FakeLink, write_mission

FOOTPRINT_M = 8.0  # the test mission's vehicles.footprint_radius_m (fence margin 3 m)
# field 120 x 90 m, no-spray zone x 40..60, y 55..75
# the gate's lead for real drones (SprayGate.for_vehicles): max_speed 6 m/s x (tick 0.5 s + the
# pump's latency 0.3 s) + the as-applied map's 1 m rim = 5.8 m, so a footprint needs 13.8 m of
# field around it and 16.8 m to the zone (+ the 3 m margin)
LEAD_M = 6.0 * (0.5 + 0.3) + 1.0
CLEAR_M = FOOTPRINT_M + LEAD_M


# (x, y, vx, vy) -> the rule that must cut the pump ("" = it keeps spraying)
CASES = [
    ((60.0, 20.0, 0.0, 0.0), ""),  # mid-field, still
    ((120.0 - CLEAR_M - 0.2, 20.0, 0.0, 0.0), ""),  # 14 m inside the east edge, still
    ((110.0, 20.0, 0.0, 0.0), "footprint_off_field"),  # 10 m inside: the lead is over the edge
    ((118.0, 20.0, 0.0, 0.0), "footprint_off_field"),  # 2 m inside: 6 m of it over the edge
    ((106.0, 20.0, 60.0, 0.0), "outside_field"),  # 4 m past the edge in 0.3 s
    ((106.0, 20.0, -40.0, 0.0), ""),  # heading back in
    ((50.0, 38.0, 0.0, 0.0), ""),  # 17 m below the no-spray zone (footprint 8 + lead + margin 3)
    ((50.0, 39.5, 0.0, 0.0), "no_spray_zone"),  # 15.5 m from it
    ((50.0, 38.0, 0.0, 8.0), "no_spray_zone"),  # closing on it: 14.6 m in 0.3 s
    ((60.0, 20.0, 0.0, 0.0, 0.0), "tank_empty"),  # our view of its tank: empty
]


@pytest.mark.parametrize(("where", "rule"), CASES)
def test_the_watchdog_cuts_the_pump_where_the_gate_forbids_it(tmp_path, where, rule):
    assert GATE_LOOKAHEAD_S == pytest.approx(0.3)  # the cases above are worked out for 0.3 s
    mission = load_mission(write_mission(tmp_path))
    assert float(mission.vehicles.footprint_radius_m) == FOOTPRINT_M
    assert float(mission.vehicles.max_speed_m_s) == 6.0
    links = [FakeLink(k + 1) for k in range(4)]

    async def main() -> Service:
        svc = Service(
            ServiceConfig(mission=mission, vehicles=("a", "b", "c", "d"), out=tmp_path / "run"), links=links
        )
        await svc.connect()
        d = svc.drones[0]
        s = d.link.state
        s.x_m, s.y_m, s.alt_m = where[0], where[1], 5.0
        s.vx_m_s, s.vy_m_s = where[2], where[3]
        if len(where) > 4:
            d.payload = where[4]
        loop = asyncio.get_running_loop()
        stop = asyncio.Event()
        tasks = [loop.create_task(d.pump()), loop.create_task(svc.watchdog.watch([d], 0.01, stop))]
        d.ready = True
        d.set_rate(0.5)
        await asyncio.sleep(0.1)  # ten watchdog periods
        stop.set()
        await d.stop_pump(1.0)
        await asyncio.wait(tasks)
        svc.run.close()
        return svc

    svc = asyncio.run(main())
    d = svc.drones[0]
    assert svc.watchdog.gate.lead_m == pytest.approx(LEAD_M)
    assert svc.watchdog.gate_reason(d) == rule
    assert links[0].sent[0] == 0.5
    if rule:
        assert links[0].sent[-1] == 0.0, links[0].sent
        assert any(f"spray gate between ticks ({rule})" in what for _, what in links[0].events)
    else:
        assert links[0].sent == [0.5], links[0].sent
