"""Exits that tell the truth, over real sockets against the emulator: a team that is not at the
field is refused before any drone arms (exit 2, one line naming the vehicle, the distance and
field.origin), and a run in which no drone ever flew exits non-zero and names why per vehicle
(a vehicle that signs its frames while `fly` has no --signing-key). ~10 s wall each.
"""

from __future__ import annotations

import csv

from tests.service_helpers import (
    fly_command,
    free_udp_port,
    run_planner,
    start_world,
    write_mission,
)

KEY = "42" * 32


def test_a_field_origin_11_km_off_is_refused_before_any_drone_arms(tmp_path):
    mp = write_mission(tmp_path, t_end=60.0)
    port = free_udp_port()
    emu = tmp_path / "emu"
    th = start_world(mp, emu, port)
    try:  # the crew's mistake: the field's origin 0.1 deg (11.1 km) north of where the drones are
        r = run_planner(
            fly_command(mp, th, tmp_path / "run", port, "--set", "field.origin.lat_deg=42.08702"), 120
        )
        armed = [v.sysid for v in th.emu.vehicles if v.armed or v.arm_t > 0]
    finally:
        th.stop()
    assert r.returncode == 2, r.stderr[-2000:]
    err = [line for line in r.stderr.splitlines() if line.strip()]
    assert len(err) == 1 and err[0].startswith("cropduster: error: vehicle 1 position"), r.stderr[-2000:]
    dist = float(err[0].split("'")[1].split(" m ")[0])
    assert 11_000 < dist < 11_150, err[0]  # 0.1 deg of latitude, less the field's own extent
    assert "field.origin" in err[0] and "max_start_distance_m = 300" in err[0], err[0]
    assert not armed
    with open(emu / "tracks.csv", newline="") as fh:
        assert all(r["armed"] == "0" for r in csv.DictReader(fh))


def test_fly_without_the_key_of_signing_vehicles_exits_1_and_says_so(tmp_path):
    """Flown with --no-guard, every vehicle is tried and named; with the guard (the default) its
    preparation stops at the first one, in one line with the same hint, exit 2."""
    mp = write_mission(tmp_path, t_end=40.0)
    port = free_udp_port()
    th = start_world(mp, tmp_path / "emu", port, signing_key=bytes.fromhex(KEY))
    try:
        guarded = run_planner(fly_command(mp, th, tmp_path / "guarded", port, "--connect-timeout", "10"), 120)
        r = run_planner(
            fly_command(mp, th, tmp_path / "run", port, "--connect-timeout", "10", "--no-guard"), 120
        )
        flew = [v.sysid for v in th.emu.vehicles if v.armed or v.arm_t > 0]
    finally:
        th.stop()
    assert guarded.returncode == 2, (guarded.returncode, guarded.stderr[-2000:])
    assert "signs its frames: give --signing-key" in guarded.stderr.strip().splitlines()[-1], guarded.stderr
    assert r.returncode == 1, (r.returncode, r.stderr[-2000:])
    assert not flew
    line = next(ln for ln in r.stderr.splitlines() if "no drone flew" in ln)
    for k in range(1, 5):
        assert f"vehicle {k} (sysid {k}) signs its frames: give --signing-key" in line, line
