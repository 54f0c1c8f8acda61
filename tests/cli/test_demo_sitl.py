"""`cropduster demo --sitl`: the demo mission on real ArduCopter SITL, the truth hosted by
`cropduster world` observing the SITL vehicles.

The flight is opt-in: enabled when ARDUCOPTER_SITL names the SITL binary (its copter.parm beside
it); run it inside a private network namespace (SITL listens on every interface):

    unshare -n bash -c 'ip link set lo up; ARDUCOPTER_SITL=/work/shared/sitl/arducopter \\
        python -m pytest tests/cli/test_demo_sitl.py -q -s'

ARDUCOPTER_SITL_SPEEDUP (default 2: ~11 minutes for both) sets the speedup of both demos
(SITL's and the emulator's).

The command-line checks run everywhere.
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from shapely.geometry import Point

from cropduster.cli.demo import drone_overrides
from cropduster.cli.main import main
from cropduster.cli.sitl import SitlTeam
from cropduster.config import load_mission
from cropduster_sim.params import SPRAY_DRONE_PARM

SITL = os.environ.get("ARDUCOPTER_SITL")
# both demos' --speedup: at 5 on a 2-core machine at load 12-18 the planner's commands fell
# behind the 3 SITL vehicles (p99 lag 310 s, final/peak 0.446); at 2 they kept up (p99 0.09 s)
SPEEDUP = os.environ.get("ARDUCOPTER_SITL_SPEEDUP", "2")
MISSION = Path("missions/demo-field.toml")
DRONES = 3


def test_each_sitl_instance_gets_its_id_ports_and_its_drones_start_point(tmp_path):
    """Instance i: -I i, MAV_SYSID i + 1, home at vehicles.initial_m[i] (mapped back through the
    field's geodetic origin), the spray-drone parameters."""
    m = load_mission(MISSION)
    team = SitlTeam(Path(sys.executable), m, tmp_path, 5.0, Path(SPRAY_DRONE_PARM))
    assert team.primary()[2] == "tcp:127.0.0.1:5780" and team.observer()[2] == "tcp:127.0.0.1:5782"
    for i, start in enumerate(m.vehicles.initial_m):
        cmd = team.command(i)
        assert f"-I{i}" in cmd
        lat, lon, alt, hdg = (float(v) for v in cmd[cmd.index("--home") + 1].split(","))
        e, n, _ = m.field.origin.to_enu(lat, lon, alt)
        assert (e, n) == pytest.approx(tuple(start), abs=0.01)
        parms = cmd[cmd.index("--defaults") + 1].split(",")
        assert str(Path(SPRAY_DRONE_PARM).resolve()) in parms
        assert Path(parms[-1]).read_text().split() == ["MAV_SYSID", str(i + 1)]


@pytest.mark.parametrize(
    "argv,fragment",
    [
        (["--sitl", "/nonexistent/arducopter"], "--sitl = '/nonexistent/arducopter'"),
        (["--sitl", "/nonexistent/arducopter", "--drones", "9"], "--drones = 9"),
        (["--drones", "0"], "--drones = '0'"),
    ],
)
def test_bad_sitl_options_are_one_line_and_exit_2(tmp_path, capsys, argv, fragment):
    assert main(["demo", "--out", str(tmp_path / "d"), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and fragment in err, err


def _demo(extra: list[str], out: Path) -> dict:
    """`cropduster demo --drones 3 --speedup SPEEDUP` (plus ``extra``) to ``out``; its summary."""
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "cropduster",
            "demo",
            "--drones",
            str(DRONES),
            "--speedup",
            SPEEDUP,
            "--out",
            str(out),
            *extra,
        ],
        capture_output=True,
        text=True,
        timeout=1700,
    )
    print(r.stdout[-3000:])
    assert r.returncode == 0, (r.stdout[-2000:], r.stderr[-2000:])
    if "--sitl" in extra:
        assert "autopilot: ArduCopter SITL" in r.stdout
    return json.loads((out / "summary.json").read_text())


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.mark.skipif(not SITL, reason="opt-in: set ARDUCOPTER_SITL to the SITL binary")
@pytest.mark.timeout(3600)  # two demos: ~150 s each at speedup 5, ~330 s at 2
def test_demo_on_three_sitl_copters_brings_the_pest_down_inside_the_fence(tmp_path):
    """3 SITL copters fly the demo mission: the world's truth ends at <= 0.5 of its peak,
    below the uncontrolled world's and within 20 % of the emulator's demo with the same 3
    drones at the same speedup; in the SITL vehicles' own telemetry as the world recorded it,
    no airborne position lies outside the field (the fence) and no spray was applied over the
    no-spray zone."""
    out = tmp_path / "demo"
    s = _demo(["--sitl", SITL], out)
    emu = _demo([], tmp_path / "emulator-demo")
    print(f"final/peak: SITL {s['final_over_peak']:.3f}, emulator {emu['final_over_peak']:.3f}")
    assert abs(s["final_over_peak"] - emu["final_over_peak"]) <= 0.2 * emu["final_over_peak"]
    assert s["autopilot"].startswith("ArduCopter SITL 4.")
    assert s["final_over_peak"] <= 0.5, s["final_over_peak"]
    assert s["final_over_peak"] < s["uncontrolled_final_over_peak"]
    m = load_mission(MISSION, overrides=drone_overrides(MISSION, DRONES))
    fence, zones = m.field.polygon, m.field.no_spray
    tele = _rows(out / "world" / "telemetry.csv")
    airborne = [t for t in tele if t["armed"] == "1" and float(t["alt_rel_m"]) > 1.0]
    assert len({t["sysid"] for t in airborne}) == DRONES and len(airborne) > 1000
    outside = [t for t in airborne if not fence.covers(Point(float(t["x_m"]), float(t["y_m"])))]
    assert outside == []
    sprays = _rows(out / "world" / "sprays.csv")
    assert len(sprays) > 100  # the SITL pumps ran, as the world read them back
    in_zone = [r for r in sprays for z in zones if z.covers(Point(float(r["x_m"]), float(r["y_m"])))]
    assert in_zone == []
