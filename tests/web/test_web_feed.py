"""LiveFeed: the recorded run's ticks fed as the service would (decision records, link states,
tank levels, the estimate as points), and what it publishes."""

from __future__ import annotations

import json
import time

import numpy as np

from cropduster.link.vehicle import VehicleState
from cropduster.web.feed import LiveFeed
from cropduster.web.state import to_json
from tests.web.test_web_playback import playback


class FakeMap:
    """Stands in for LiveMap: keeps what was published."""

    def __init__(self, clients: int = 1) -> None:
        self.states: list = []
        self.heat = None
        self.clients = clients
        self.heat_period_s = 1.0

    def publish(self, state) -> None:
        self.states.append(state)

    def publish_heat(self, layers) -> None:
        self.heat = layers


def link_states(pb, t: float, k: int) -> list[VehicleState]:
    """The link states a service would hold at t, from the recorded tlogs."""
    out = []
    for i in range(len(pb.tracks)):
        d = pb.drone(i, t, k)
        out.append(
            VehicleState(
                system_id=d.sysid,
                mode=d.mode,
                armed=d.armed,
                x_m=d.x_m,
                y_m=d.y_m,
                vx_m_s=1.0,
                vy_m_s=0.0,
                battery_pct=d.battery_pct,
                spray_rate=d.pump_fraction,
            )
        )
    return out


def test_the_feed_publishes_each_tick_and_logs_each_intervention_once():
    pb = playback()
    fake = FakeMap()
    feed = LiveFeed(fake, pb.mission)
    rng = np.random.default_rng(0)
    pts = rng.uniform((0, 0), (200, 150), (500, 2))
    costs = []
    for k, rec in enumerate(pb.decisions):
        t = float(rec["t"])
        states = link_states(pb, t, k)
        a = time.perf_counter()
        feed.tick(
            t,
            rec,
            states,
            tank_pct=[100.0] * 4,
            last_telemetry_s=[t - 0.1] * 4,
            lag_s=0.01,
            density=lambda t=t: (pts, np.full(len(pts), t)),
        )
        costs.append(time.perf_counter() - a)
        st = fake.states[-1]
        assert st.t_s == round(t, 3)
        for d, s in zip(st.drones, states, strict=True):
            assert (d.x_m, d.y_m, d.pump) == (s.x_m, s.y_m, s.spray_rate > 0.005)
            assert d.heading_deg == 90.0 and d.link_age_s == 0.1
    assert len(fake.states) == len(pb.decisions)
    last = fake.states[-1]
    off = [iv for iv in last.interventions if iv.rule == "footprint_off_field"]
    assert sorted(iv.vehicle for iv in off if iv.t_s == 40.0) == [0, 1, 2, 3]  # once, not every tick
    times = [iv.t_s for iv in last.interventions]
    assert times == sorted(times, reverse=True)
    assert all(len(d.track) <= 30 for d in last.drones) and len(last.drones[0].track) >= 20
    layers = fake.heat()  # the grids, made only when a browser is due them
    assert layers.estimate.vmax == 70.0 and layers.coverage.vmax > 0
    assert sum(v for v in layers.coverage.values if v) > 0
    msg = json.loads(to_json("state", last))
    assert msg["data"]["lag_s"] == 0.01 and len(msg["data"]["cells"]) == 4
    assert float(np.mean(costs)) < 0.005  # a tick's share: well under a millisecond on a quiet machine


def test_the_estimate_is_read_only_when_a_browser_is_due_it_and_readings_keep_the_latest():
    pb = playback()
    fake = FakeMap(clients=0)
    feed = LiveFeed(fake, pb.mission, max_readings=3)
    states = link_states(pb, 50.0, 250)
    pts = np.array([[10.0, 10.0], [150.0, 40.0]])
    kw = {"tank_pct": [50.0] * 4, "last_telemetry_s": [float("-inf")] * 4}
    assert not feed.heat_due()  # nobody watches: the planner need not read its estimate
    feed.tick(50.0, pb.decisions[250], states, **kw)
    assert fake.heat().estimate is None and fake.states[-1].drones[0].link_age_s is None
    fake.clients = 1
    assert feed.heat_due()
    feed.tick(50.2, pb.decisions[251], states, density=(pts, np.array([1.0, 9.0])), **kw)
    assert not feed.heat_due()  # just taken: not again within the heat period
    feed.readings([(1.0, 2.0, 3.0, False, ""), (4.0, 5.0, float("nan"), True, "malformed: x")])
    feed.readings([(6.0, 7.0, -1.0, True, "negative"), (8.0, 9.0, 2.0, False, "")])
    feed.tick(50.4, pb.decisions[252], states, **kw)  # the last estimate given stays
    est = fake.heat().estimate
    assert est.vmax == 9.0 and {v for v in est.values if v is not None} == {1.0, 9.0}
    shown = fake.states[-1].readings
    assert [(r.x_m, r.rejected, r.reason) for r in shown] == [
        (4.0, True, "malformed: x"),
        (6.0, True, "negative"),
        (8.0, False, ""),
    ]
    assert shown[0].value == 0.0  # a NaN reading is drawn, at 0
