"""The pump of a drone its own failsafe landed stays off: a two-way link cut mid-spray, the GCS
failsafe LANDs and disarms the drone (its DO_SET_SERVO output holds the spraying PWM through it:
docs/autopilot-notes.md#pump-through-failsafes), then the link comes back. The planner must turn
that pump off and never on again while the drone sits on the ground, out of its control. Judged
on the vehicle side: SERVO_OUTPUT_RAW read on a second connection to the emulated vehicle.
~15 s wall (speedup 15).
"""

from __future__ import annotations

import csv
import json
import threading
import time

from cropduster_sim.testing import Gcs
from tests.service_helpers import (
    CutProxy,
    decisions,
    fly_command,
    free_udp_port,
    start_planner,
    start_world,
    wait_line,
    write_mission,
)

SPEEDUP = 15.0
GCS_TIMEOUT_S = 22.5  # 1.5 s of wall time at 15x, the least the link sets
WATCH_S = 40.0  # vehicle seconds the landed drone's pump is watched after the link is back
OFF_WITHIN_S = 6.0  # vehicle seconds: the link timeout, a tick and a pump command's round trip


class ServoWatch:
    """A second client of one emulated vehicle (a thread): every SERVO_OUTPUT_RAW's pump output
    with the vehicle's own time (s). No HEARTBEAT and system id 200: the vehicle's GCS failsafe
    watches the planner alone."""

    def __init__(self, port: int, servo: int) -> None:
        self.g = Gcs(port, source_system=200)
        self.servo = servo
        self.samples: list[tuple[float, int]] = []
        self._stop = False
        assert self.g.request(36, 10.0) is not None  # SERVO_OUTPUT_RAW at 10 Hz
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        """The thread's loop."""
        while not self._stop:
            m = self.g.recv("SERVO_OUTPUT_RAW", timeout=0.2)
            if m is not None and m.port == 0:
                self.samples.append((m.time_usec / 1e6, int(getattr(m, f"servo{self.servo}_raw"))))

    def close(self) -> None:
        """Stop and release the connection."""
        self._stop = True
        self.thread.join(3)
        self.g.close()


def test_a_drone_landed_by_its_failsafe_is_never_pumped_once_its_link_is_back(tmp_path):
    # DO_SET_SERVO pump, LAND. The mission's end lies well past the watch: the world's clock runs
    # from the emulator's start, and a loaded machine starts the planner and its spraying late.
    # The test ends the planner itself. The drone cut is the first to spray (each link through
    # its own proxy): a fixed one may have its coverage cell at the edge, gated off all along.
    mp = write_mission(tmp_path, t_end=600.0, gcs_timeout=GCS_TIMEOUT_S)
    port = free_udp_port()
    th = start_world(mp, tmp_path / "emu", port, speedup=SPEEDUP)
    proxies = [CutProxy(p, both_ways=True) for _, p in th.addresses]
    conns = [f"tcp:127.0.0.1:{x.port}" for x in proxies]
    out = tmp_path / "run"
    # --no-guard: the planner's own rule is under test (the on-board guard would also hold the
    # pump of a disarmed drone off: tests/onboard/)
    proc = start_planner(fly_command(mp, th, out, port, "--no-guard", speedup=SPEEDUP, vehicles=conns))
    watch = None
    try:
        wait_line(proc, "vehicles connected", 60)
        end = time.monotonic() + 60
        while not any(u.spray_fraction > 0 for u in th.emu.vehicles):  # the planner pumps one
            assert time.monotonic() < end and proc.poll() is None, "no vehicle sprayed"
            time.sleep(0.005)
        k = next(i for i, u in enumerate(th.emu.vehicles) if u.spray_fraction > 0)
        v, proxy = th.emu.vehicles[k], proxies[k]
        pwm_off = int(v.params["SERVO9_MIN"])
        watch = ServoWatch(th.addresses[k][1], 9)
        proxy.cut = True
        t_cut = v.t
        while v.armed:  # the failsafe LAND: touchdown, disarm
            assert v.t < t_cut + GCS_TIMEOUT_S + 60, f"vehicle {k + 1} still armed after the cut"
            time.sleep(0.02)
        held = v.spray_fraction  # the servo output holds its PWM through LAND and disarm
        proxy.cut = False
        t_back = v.t
        while v.t < t_back + WATCH_S:
            assert proc.poll() is None, proc.stderr.read()
            time.sleep(0.05)
        end = time.monotonic() + 30
        while not (watch.samples and watch.samples[-1][0] >= t_back + WATCH_S):  # its reader lags
            assert time.monotonic() < end, watch.samples[-1:]
            time.sleep(0.05)
        samples = list(watch.samples)
        proc.terminate()
        rc = proc.wait(60)
        _, err = proc.communicate()
    finally:
        if watch is not None:
            watch.close()
        if proc.poll() is None:
            proc.kill()
        for x in proxies:
            x.close()
        th.stop()
    assert held > 0, "the pump was already off on the ground: nothing for the planner to do"
    assert not v.armed
    after = [(t, pwm) for t, pwm in samples if t >= t_back]
    assert after and after[-1][0] >= t_back + WATCH_S - 2.0, after[-3:]
    off = [t for t, pwm in after if pwm <= pwm_off]
    assert off and off[0] <= t_back + OFF_WITHIN_S, after[:20]  # turned off once the link is back
    on_again = [(t, pwm) for t, pwm in after if t > off[0] and pwm > pwm_off]
    assert not on_again, on_again[:10]  # and never on again on the ground
    assert rc == 0, err[-2000:]
    # the cut said once ("link quiet: pump off"), however long its pump-off went unanswered
    summary = json.loads((out / "summary.json").read_text())
    quiet = [w for _, w in summary["vehicles"][k]["events"] if w == "link quiet: pump off"]
    assert len(quiet) == 1, len(quiet)
    # the planner said why: out of its control, out of the coverage
    ivs = [iv for rec in decisions(out) for iv in rec.get("interventions", []) if iv["vehicle"] == k]
    assert any(iv["rule"] == "off_control" and "disarmed" in iv["detail"] for iv in ivs), ivs


def test_with_relaunch_the_landed_drone_takes_off_again_and_sprays_only_airborne(tmp_path):
    """`fly --relaunch`: the same cut; once its link is back the landed drone is taken off
    again, rejoins the coverage, and its pump runs only while it is armed and above
    vehicles.min_spray_alt_m (the emulator's own track of it, every simulated second). The
    drone cut is the first to spray (each link goes through its own proxy): a fixed one may
    have its coverage cell at the field's edge, its footprint gated off the whole flight."""
    mp = write_mission(tmp_path, t_end=260.0, gcs_timeout=GCS_TIMEOUT_S)
    port = free_udp_port()
    emu = tmp_path / "emu"
    th = start_world(mp, emu, port, speedup=SPEEDUP)
    proxies = [CutProxy(p, both_ways=True) for _, p in th.addresses]
    conns = [f"tcp:127.0.0.1:{x.port}" for x in proxies]
    out = tmp_path / "run"
    proc = start_planner(
        fly_command(mp, th, out, port, "--relaunch", "--no-guard", speedup=SPEEDUP, vehicles=conns)
    )
    try:
        wait_line(proc, "vehicles connected", 60)
        end = time.monotonic() + 60
        while not any(u.spray_fraction > 0 for u in th.emu.vehicles):
            assert time.monotonic() < end and proc.poll() is None, "no vehicle sprayed"
            time.sleep(0.005)
        k = next(i for i, u in enumerate(th.emu.vehicles) if u.spray_fraction > 0)
        v, proxy = th.emu.vehicles[k], proxies[k]
        proxy.cut = True
        t_cut = v.t
        while v.armed:
            assert v.t < t_cut + GCS_TIMEOUT_S + 60, f"vehicle {k + 1} still armed after the cut"
            time.sleep(0.02)
        proxy.cut = False
        t_back = v.t
        while not (v.armed and v.alt_above_home > 2.0):  # taken off again
            assert v.t < t_back + 60, f"vehicle {k + 1} was not taken off again"
            assert proc.poll() is None, proc.stderr.read()
            time.sleep(0.02)
        rc = proc.wait(120)
        _, err = proc.communicate()
    finally:
        if proc.poll() is None:
            proc.kill()
        for x in proxies:
            x.close()
        th.stop()
    assert rc == 0, err[-2000:]
    with open(emu / "tracks.csv", newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r["sysid"] == str(k + 1) and float(r["t_s"]) > t_back + 3.0]
    spraying = [r for r in rows if float(r["spray_fraction"]) > 0]
    assert spraying, f"vehicle {k + 1} never sprayed again after its relaunch"
    bad = [r for r in spraying if r["armed"] != "1" or float(r["alt_m"]) <= 1.0]
    assert not bad, bad[:5]  # its pump ran only while it flew
    summary = json.loads((out / "summary.json").read_text())
    said = [w for _, w in summary["vehicles"][k]["events"]]
    assert "relaunch: taking off again (--relaunch)" in said, said[-20:]
