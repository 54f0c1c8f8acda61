"""`cropduster demo --px4-sitl`: the demo mission on real PX4 SITL (SIH), the truth hosted by
`cropduster world` observing each instance's GCS link.

The flight is opt-in: enabled when PX4_SITL names the PX4 SITL folder (bin/px4, etc/); run it
inside a private network namespace (PX4 opens UDP ports):

    unshare -n bash -c 'ip link set lo up; PX4_SITL=/work/shared/px4sitl \\
        python -m pytest tests/cli/test_demo_px4_sitl.py -q -s'

PX4_SITL_SPEEDUP (default 3) sets the demo's speedup. The other checks run everywhere.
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
from cropduster.cli.px4sitl import Px4Team, runtime_folder
from cropduster.config import load_mission

PX4 = os.environ.get("PX4_SITL")
SPEEDUP = os.environ.get("PX4_SITL_SPEEDUP", "3")
MISSION = Path("missions/demo-field.toml")
DRONES = 2


def _fake_px4(root: Path) -> Path:
    """A PX4 SITL folder as the shared one holds it: bin/px4, its px4-* commands as 3-byte
    text stubs, px4-alias.sh, etc/."""
    (root / "bin").mkdir(parents=True)
    (root / "etc" / "init.d-posix").mkdir(parents=True)
    (root / "bin" / "px4").write_bytes(b"\x7fELF fake")
    for name in ("px4-commander", "px4-ekf2", "px4-mavlink"):
        (root / "bin" / name).write_text("px4")
    (root / "bin" / "px4-alias.sh").write_text("alias x=y\n")
    return root


def test_the_runtime_folder_links_every_px4_command_to_the_binary(tmp_path):
    """PX4's init scripts run `px4-<module>`: each must resolve to bin/px4 (a stub would be
    run as a shell script), px4-alias.sh stays a file, etc/ is the folder's."""
    src = _fake_px4(tmp_path / "shared")
    exe = runtime_folder(src, tmp_path / "run")
    assert exe.read_bytes() == b"\x7fELF fake"
    for name in ("px4-commander", "px4-ekf2", "px4-mavlink"):
        link = exe.parent / name
        assert link.is_symlink() and link.resolve() == exe.resolve()
    assert not (exe.parent / "px4-alias.sh").is_symlink()
    assert (exe.parent.parent / "etc").resolve() == (src / "etc").resolve()


def test_each_px4_instance_gets_its_ports_its_pump_output_and_its_drones_start_point(tmp_path):
    """Instance i (`-i i`): offboard link 14540 + i, GCS link 18570 + i (PX4's px4-rc.mavlink),
    home at vehicles.initial_m[i] through the field's origin, PWM_MAIN_FUNC<pump_servo> = 301
    (Actuator Set 1, the output DO_SET_ACTUATOR p1 drives), the SIH clock at the speedup."""
    m = load_mission(MISSION)
    team = Px4Team(_fake_px4(tmp_path / "shared"), m, tmp_path / "w", 3.0)
    assert team.primary()[1] == "udpin:127.0.0.1:14541" and team.observer()[1] == "udpout:127.0.0.1:18571"
    for i, start in enumerate(m.vehicles.initial_m):
        cmd = team.command(tmp_path / "x" / "bin" / "px4", i)
        assert cmd[cmd.index("-i") + 1] == str(i)
        env = team.env(i)
        e, n, _ = m.field.origin.to_enu(
            float(env["PX4_HOME_LAT"]), float(env["PX4_HOME_LON"]), float(env["PX4_HOME_ALT"])
        )
        assert (e, n) == pytest.approx(tuple(start), abs=0.01)
        assert env[f"PX4_PARAM_PWM_MAIN_FUNC{m.vehicles.pump_servo}"] == "301"
        assert env["PX4_SIM_SPEED_FACTOR"] == "3" and env["PX4_SIM_MODEL"] == "sihsim_quadx"


@pytest.mark.parametrize(
    "argv,fragment",
    [
        (["--px4-sitl", "/nonexistent/px4sitl"], "--px4-sitl = '/nonexistent/px4sitl'"),
        (["--px4-sitl", "/nonexistent/px4sitl", "--sitl", "/x"], "not both"),
    ],
)
def test_bad_px4_options_are_one_line_and_exit_2(tmp_path, capsys, argv, fragment):
    assert main(["demo", "--out", str(tmp_path / "d"), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and fragment in err, err


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


@pytest.mark.skipif(not PX4, reason="opt-in: set PX4_SITL to the PX4 SITL folder")
@pytest.mark.timeout(1800)  # ~5 minutes at speedup 3
def test_demo_on_two_px4_copters_brings_the_pest_down_inside_the_fence(tmp_path):
    """2 PX4 SITL copters fly the demo mission with its refills: the world's truth ends at <= 0.5
    of its peak and below the uncontrolled world's, each drone refilled at least once; the world
    read the pumps back from PX4's SERVO_OUTPUT_RAW; in the vehicles' own telemetry no airborne
    position lies outside the field and no spray was applied over the no-spray zone."""
    out = tmp_path / "demo"
    argv = ["demo", "--px4-sitl", PX4, "--drones", str(DRONES), "--speedup", SPEEDUP, "--out", str(out)]
    r = subprocess.run(
        [sys.executable, "-m", "cropduster", *argv], capture_output=True, text=True, timeout=1700
    )
    print(r.stdout[-3000:])
    assert r.returncode == 0, (r.stdout[-2000:], r.stderr[-2000:])
    assert "autopilot: PX4 SITL" in r.stdout
    s = json.loads((out / "summary.json").read_text())
    assert s["autopilot"].startswith("PX4 SITL 1.")
    assert s["final_over_peak"] <= 0.5, s["final_over_peak"]
    assert s["final_over_peak"] < s["uncontrolled_final_over_peak"]
    # each drone landed for a refill and took off again (PX4 arms again only after HOLD)
    assert all(n >= 1 for n in s["refills"]), s["refills"]
    m = load_mission(MISSION, overrides=drone_overrides(MISSION, DRONES))
    fence, zones = m.field.polygon, m.field.no_spray
    tele = _rows(out / "world" / "telemetry.csv")
    airborne = [t for t in tele if t["armed"] == "1" and float(t["alt_rel_m"]) > 1.0]
    assert len({t["sysid"] for t in airborne}) == DRONES and len(airborne) > 1000
    outside = [t for t in airborne if not fence.covers(Point(float(t["x_m"]), float(t["y_m"])))]
    assert outside == []
    sprays = _rows(out / "world" / "sprays.csv")
    assert len(sprays) > 100  # the PX4 pumps ran, as the world read them back
    in_zone = [r for r in sprays for z in zones if z.covers(Point(float(r["x_m"]), float(r["y_m"])))]
    assert in_zone == []
