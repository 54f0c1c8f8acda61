"""The live map's refill panel: the crew's phases, the tender's slot and its queue as the page
receives them (cropduster.cli.live.refill_view through LiveFeed). The truth is the crew itself:
the queue the map shows is the order in which the tender then serves the drones, and each
drone's waiting time is the mission time since it joined the queue."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from cropduster.cli.live import refill_view
from cropduster.config import load_mission
from cropduster.controller_io import Observations
from cropduster.refills import Phase, RefillCrew
from cropduster.web.feed import LiveFeed
from cropduster.web.state import to_json
from tests.web.test_web_feed import FakeMap, link_states
from tests.web.test_web_playback import playback

DEMO = Path(__file__).resolve().parents[2] / "missions" / "demo-field.toml"
STATION = (60.0, 12.0)


def _obs(m, left_frac: list[float]) -> Observations:
    n = int(m.vehicles.count)
    pos = np.asarray(m.vehicles.initial_m, dtype=float) + [0.0, 60.0]
    return Observations(pos, np.zeros((n, 2)), np.array(left_frac) * float(m.vehicles.payload), np.zeros(n))


def test_the_map_shows_the_queue_in_the_order_the_tender_serves_it() -> None:
    sets = ("vehicles.tank_l=5.0", "vehicles.refill_below=0.15", "refill.stagger=false", "refill.refill_s=20")
    m = load_mission(DEMO, (*sets, f"refill.station_m=[{STATION[0]}, {STATION[1]}]", "refill.stations=1"))
    crew = RefillCrew(m, lambda xy: xy, period_s=0.2)
    link, rates = np.ones(4, dtype=bool), np.zeros(4)
    crew.step(0.0, _obs(m, [0.9, 0.9, 0.9, 0.1]), link, rates)  # drone 3 takes the tender
    crew.step(1.0, _obs(m, [0.9, 0.12, 0.9, 0.1]), link, rates)  # drone 1 queues
    crew.step(2.5, _obs(m, [0.9, 0.12, 0.05, 0.1]), link, rates)  # drone 2, emptier, queues
    obs = _obs(m, [0.9, 0.12, 0.05, 0.1])
    view = refill_view(crew, 4.0, obs)
    assert view.phases == ["flying", "queued", "queued", "to_station"]
    assert view.serving == [3] and view.stations == [list(STATION)]
    assert [(q.vehicle, q.waiting_s) for q in view.queue] == [(2, 1.5), (1, 3.0)]  # most urgent first

    shown = [q.vehicle for q in view.queue]
    served = []
    for t in (25.0, 50.0):  # the tender frees its slot twice: who does it take?
        crew.slots.clear()
        for i, p in enumerate(crew.phase):
            if p is Phase.TO_STATION:
                crew.phase[i] = Phase.FLYING
        crew.serve(t, obs)
        served += [i for i in shown if crew.phase[i] is Phase.TO_STATION and i not in served]
    assert served == shown
    assert crew.queue_s[2] == pytest.approx(25.0 - 2.5) and crew.queue_s[1] == pytest.approx(50.0 - 1.0)
    assert refill_view(crew, 50.0, obs).queue == []


def test_the_feed_sends_the_refill_view_to_the_page() -> None:
    pb = playback()
    fake = FakeMap()
    feed = LiveFeed(fake, pb.mission)
    m = load_mission(DEMO, ("vehicles.refill_below=0.15",))
    crew = RefillCrew(m, lambda xy: xy, period_s=0.2)
    crew.step(0.0, _obs(m, [0.9, 0.1, 0.9, 0.9]), np.ones(4, dtype=bool), np.zeros(4))
    rec = pb.decisions[10]
    kw = {"tank_pct": [90.0, 10.0, 90.0, 90.0], "last_telemetry_s": [0.0] * 4}
    feed.tick(
        float(rec["t"]),
        rec,
        link_states(pb, float(rec["t"]), 10),
        refill=refill_view(crew, 0.0, _obs(m, [0.9] * 4)),
        **kw,
    )
    data = json.loads(to_json("state", fake.states[-1]))["data"]
    assert data["refill"]["phases"] == ["flying", "to_station", "flying", "flying"]
    homes = sorted([round(float(x), 2), round(float(y), 2)] for x, y in m.vehicles.initial_m)
    assert data["refill"]["stations"] == homes  # each drone's own station: its home
    assert data["refill"]["serving"] == [1] and data["refill"]["queue"] == []
