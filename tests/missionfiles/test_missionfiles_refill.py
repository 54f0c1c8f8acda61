"""`cropduster plan` with a refill tender: a sortie followed by a refill ends landed at the
station (NAV_LAND there in the written .plan and .waypoints), the next takes off from it, and
the prediction replays the next sortie only after the closed loop's queue and `refill_s`
(cropduster.missionfiles.refill_plan). The truth is the closed loop the plan came from
(`cropduster simulate`'s own refills and queue) and the files as read back."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from cropduster.cli.main import main
from cropduster.config import load_mission
from cropduster.link.codec import mavlink as M
from cropduster.missionfiles import read_mission_file
from cropduster.missionfiles.output import write_plan_files
from cropduster.missionfiles.planning import field_origin, plan_mission

DEMO = Path(__file__).resolve().parents[2] / "missions" / "demo-field.toml"
STATION = (60.0, 12.0)  # one tender on the south edge, between the homes
REFILL_S = 20.0
SETS = (
    "vehicles.tank_l=5.0",  # a quarter tank: every drone refills, one tender: they queue
    f"refill.refill_s={REFILL_S}",
    f"refill.station_m=[{STATION[0]}, {STATION[1]}]",
    "refill.stations=1",
    "run.t_end_s=300",
    "control.estimator='readings'",  # the cheap density source: the cut is what is tested
)


@pytest.mark.slow
def test_sorties_end_landed_at_the_station_and_the_prediction_waits_the_queue(tmp_path: Path) -> None:
    m = load_mission(DEMO, SETS)
    plan = plan_mission(m)
    out = tmp_path / "plan"
    s = write_plan_files(plan, out, ("plan", "wpl"))
    # the closed loop the plan came from, as `cropduster simulate` runs it
    sim_out = tmp_path / "sim"
    args = ["simulate", str(DEMO), "--out", str(sim_out), "--no-baseline"]
    for x in (*SETS, 'run.outputs=["summary.json"]'):
        args += ["--set", x]
    assert main(args) == 0
    sim = json.loads((sim_out / "summary.json").read_text())
    assert sum(sim["refills"]) >= 4 and sum(sim["refill_queue_s"]) > 0, sim["refills"]
    lat, lon, _ = field_origin(m).to_geodetic(*STATION, 0.0)
    landed = queued = 0
    for fl, d in zip(plan.flights, s["drones"], strict=True):
        assert d["sortie_end"][-1] == "rtl" and len(d["sortie_start_s"]) == d["sorties"]
        # a sortie ends at the station once per refill the closed loop completed and sprayed after
        assert d["sortie_end"].count("station") <= sim["refills"][fl.index]
        assert sum(d["refill_queue_s"]) <= sim["refill_queue_s"][fl.index] + 1e-6
        files = [f for f in d["files"] if f.endswith((".plan", ".waypoints"))]
        for k, srt in enumerate(fl.sorties):
            for name in files[2 * k : 2 * k + 2]:  # its .plan and .waypoints, as read back
                items = read_mission_file(out / name).items
                last = items[-1]
                if srt.land_m is None:
                    assert last.command == M.MAV_CMD_NAV_RETURN_TO_LAUNCH, name
                    continue
                assert last.command == M.MAV_CMD_NAV_LAND, name
                assert abs(last.lat_deg - lat) < 1e-7 and abs(last.lon_deg - lon) < 1e-7, name
                wp = [it for it in items[:-1] if it.command == M.MAV_CMD_NAV_WAYPOINT][-1]
                here = field_origin(m).to_enu(wp.lat_deg, wp.lon_deg, field_origin(m).alt_m)
                assert np.hypot(here[0] - STATION[0], here[1] - STATION[1]) < 2.0, (name, here)
            if srt.land_m is None:
                continue
            landed += 1
            nxt = fl.sorties[k + 1]
            assert nxt.from_station and np.hypot(*(nxt.xy_m[0] - STATION)) < 2.0
            # the prediction: the last spray before this refill and the first after it are at
            # least the queue and the crew's refill_s apart on the mission clock
            on = np.flatnonzero(srt.level > 0)
            stop = srt.start_s + float(srt.t_s[on[-1] + 1])
            on2 = np.flatnonzero(nxt.level > 0)
            again = nxt.start_s + float(nxt.t_s[on2[0]]) if len(on2) else np.inf
            assert again - stop >= srt.queue_s + REFILL_S, (fl.index, k, stop, again, srt.queue_s)
            queued += srt.queue_s > 0
    assert landed >= 4 and queued >= 1, (landed, queued)
    assert 0 < s["predicted"]["reduction"] < 1
