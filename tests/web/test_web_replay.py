"""`cropduster replay --web`: the live map fed by the replay's own ticks, read by a WebSocket
client as a page reads it. The recorded run's readings (tests/data/web-run) are replayed twice,
with and without the map: the decisions are byte-identical (the map only watches), the drones on
the map are where the replay's own tlogs (pymavlink) put them at each state's mission time, and
the truth beside the estimate is the recorded run's emulator/truth.npz at the grid's time. ~25 s.
"""

from __future__ import annotations

import asyncio
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from cropduster.config import load_mission
from tests.web.test_web_fixture import FIXTURE, MISSION, T_END_S


def replay(out: Path, *extra: str) -> subprocess.Popen:
    """`cropduster replay` of the fixture's readings into ``out``."""
    cmd = [sys.executable, "-m", "cropduster", "replay", str(FIXTURE / "readings.csv")]
    return subprocess.Popen(
        [*cmd, "--mission", str(MISSION), "--out", str(out), *extra],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )


async def read_map(url: str) -> list[dict]:
    """Every message of the map's WebSocket until the server closes it (the replay's end)."""
    import aiohttp

    ws_url = url.split("?")[0].rstrip("/") + "/ws"
    got = []
    async with aiohttp.ClientSession() as s, s.ws_connect(ws_url, max_msg_size=0) as ws:
        async for m in ws:
            got.append(json.loads(m.data))
    return got


def tlog_positions(path: Path, sysid: int) -> dict[int, tuple[float, float]]:
    """GLOBAL_POSITION_INT by pymavlink, keyed on time_boot_ms (the lockstep vehicle boots at
    mission time 0), as local metres."""
    origin = load_mission(MISSION).field.origin
    assert origin is not None
    data, i, out = path.read_bytes(), 0, {}
    mav = mavlink2.MAVLink(None)
    mav.robust_parsing = True
    while i < len(data):
        i += 8  # the tlog's microsecond stamp
        n = (12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)) if data[i] == 0xFD else 8 + data[i + 1]
        for m in mav.parse_buffer(data[i : i + n]) or []:
            if m.get_type() == "GLOBAL_POSITION_INT" and m.get_srcSystem() == sysid:
                x, y, _ = origin.to_enu(m.lat / 1e7, m.lon / 1e7, origin.alt_m)
                out[int(m.time_boot_ms)] = (x, y)
        i += n
    return out


def test_replay_web_shows_the_replay_as_it_runs_and_changes_none_of_its_decisions(tmp_path):
    plain = replay(tmp_path / "plain")
    watched = replay(tmp_path / "web", "--web", "127.0.0.1:0")
    assert watched.stdout is not None and watched.stderr is not None
    line = watched.stdout.readline()
    assert "cropduster replay: live map at http://127.0.0.1:" in line, (line, watched.stderr.read())
    messages = asyncio.run(read_map(line.split(" at ", 1)[1].strip()))
    for p in (plain, watched):
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err[-2000:]
    decisions = (tmp_path / "plain" / "decisions.jsonl").read_bytes()
    assert decisions == (tmp_path / "web" / "decisions.jsonl").read_bytes()

    states = [m["data"] for m in messages if m["type"] == "state" and "t_s" in m["data"]]
    ts = [s["t_s"] for s in states]
    last_tick = json.loads(decisions.splitlines()[-1])["t"]
    assert last_tick > T_END_S - 5.0 and ts == sorted(ts) and len(states) >= 20  # paced at 10x: ~5 Hz
    assert ts[0] < T_END_S / 2 and ts[-1] == last_tick  # the map sees the run to its last tick
    tlogs = {k: tlog_positions(tmp_path / "web" / f"vehicle-{k}.tlog", k) for k in (1, 2, 3, 4)}
    checked = 0
    for s in states:
        assert s["lag_s"] == 0.0  # a simulated clock: every tick on time
        for d in s["drones"]:
            ms = round(s["t_s"] * 1000)
            x, y = tlogs[d["sysid"]].get(ms) or tlogs[d["sysid"]][ms - 1]  # boot_ms truncates
            assert np.hypot(d["x_m"] - x, d["y_m"] - y) < 0.1, (s["t_s"], d["sysid"])
            checked += 1
    assert checked >= 80

    summ = json.loads((FIXTURE / "summary.json").read_text())
    with np.load(FIXTURE / "emulator" / "truth.npz") as z:
        t_truth, values = z["t_s"] - float(summ["truth_offset_s"]), z["values"].astype(float)
    heats = [m["data"] for m in messages if m["type"] == "heat"]
    assert len(heats) >= 3 and all(h["truth"] is not None for h in heats)
    for h in heats:
        t = min(max(h["t_s"], t_truth[0]), t_truth[-1])
        k = min(max(int(np.searchsorted(t_truth, t)), 1), len(t_truth) - 1)
        w = (t - t_truth[k - 1]) / (t_truth[k] - t_truth[k - 1])
        want = (1 - w) * values[k - 1] + w * values[k]  # linear in time between two frames
        got = np.array([np.nan if v is None else v for v in h["truth"]["values"]], dtype=float)
        assert got.size == want.size and np.allclose(got, want.ravel(), atol=1.5e-3, equal_nan=True)
    assert len({round(sum(v or 0 for v in h["truth"]["values"]), 2) for h in heats}) >= 3


def test_replay_refuses_a_bad_web_address_in_one_line(tmp_path):
    p = replay(tmp_path / "bad", "--web", "127.0.0.1:http")
    out, err = p.communicate(timeout=60)
    assert p.returncode == 2 and len(err.strip().splitlines()) == 1 and "--web" in err, err
    assert not (tmp_path / "bad" / "decisions.jsonl").exists()
