"""`cropduster fly` with the pump guard against the emulator hosting a mission's world: fly
prepares every vehicle, then a spraying drone's link is cut both ways (a relay that drops
everything) and later the planner is SIGKILLed; each time the pump goes off within CDG_TIMEOUT +
0.3 s, as the vehicles' own SERVO_OUTPUT_RAW show on independent connections (guard_helpers).

Speedup 3: CDG_TIMEOUT is its default 1.5 s there (cropduster.service.guard.guard_timeout_s)."""

from __future__ import annotations

import os
import signal
import time

from cropduster.service.guard import guard_timeout_s
from tests.guard_helpers import CutRelay, Observer
from tests.service_helpers import (
    fly_command,
    free_udp_port,
    start_planner,
    start_world,
    wait_line,
    write_mission,
)

SPEEDUP = 3.0
PWM_OFF = 1000  # spray-drone.parm: SERVO9_MIN
BOUND_S = 1.5 + 0.3


def spraying(observers: list[Observer], skip: set[int]) -> int | None:
    """The index of a drone whose pump runs now (not in ``skip``), else None."""
    for i, o in enumerate(observers):
        if i not in skip and (o.latest() or 0) > PWM_OFF:
            return i
    return None


def wait_spraying(observers: list[Observer], skip: set[int], timeout_s: float) -> int:
    """Wait (wall) for a drone to spray; its index."""
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        i = spraying(observers, skip)
        if i is not None:
            return i
        time.sleep(0.02)
    raise AssertionError(f"no drone sprayed within {timeout_s:g} s")


def test_a_cut_link_and_a_killed_planner_stop_the_pumps_on_board(tmp_path):
    assert guard_timeout_s(SPEEDUP) == 1.5
    mp = write_mission(tmp_path, t_end=400.0)
    port = free_udp_port()
    th = start_world(mp, tmp_path / "emu", port, speedup=SPEEDUP)
    relays = [CutRelay(p) for _, p in th.addresses]
    observers: list[Observer] = []
    proc = None
    try:
        vehicles = [f"tcp:127.0.0.1:{r.port}" for r in relays]
        proc = start_planner(fly_command(mp, th, tmp_path / "run", port, speedup=SPEEDUP, vehicles=vehicles))
        observers = [Observer(p, sysid=i + 1) for i, (_, p) in enumerate(th.addresses)]
        wait_line(proc, "flying", timeout=120)
        for v in th.vehicles:
            assert v.onboard.boots == 2  # fly uploaded the guard and rebooted to load it

        # a two-way cut of one spraying drone's link
        cut = wait_spraying(observers, set(), 120)
        time.sleep(20 / SPEEDUP)  # all well for a while longer: the guard forces nothing
        forced = [e for v in th.vehicles for _, e in v.events if e.startswith("script forced")]
        assert forced == []
        v = th.vehicles[cut]
        relays[cut].cut()
        t_cut = float(th.call(lambda: v.t - v.t_boot))
        assert observers[cut].wait_pwm(PWM_OFF, 10)
        off = observers[cut].first_at(PWM_OFF, t_cut) - t_cut
        print(f"link of drone {cut + 1} cut both ways: pump off {off:.2f} s later")
        assert 0.0 < off <= BOUND_S

        # the planner killed while another drone sprays
        other = wait_spraying(observers, {cut}, 120)
        running = [i for i in range(len(observers)) if i != cut and (observers[i].latest() or 0) > PWM_OFF]
        assert other in running or spraying(observers, {cut}) is not None
        os.kill(proc.pid, signal.SIGKILL)
        killed = {i: float(th.call(lambda v=th.vehicles[i]: v.t - v.t_boot)) for i in running}
        proc.wait(10)
        for i, t_kill in killed.items():
            assert observers[i].wait_pwm(PWM_OFF, 10)
            off = observers[i].first_at(PWM_OFF, t_kill) - t_kill
            print(f"planner SIGKILLed: drone {i + 1}'s pump off {off:.2f} s later")
            assert 0.0 < off <= BOUND_S
        assert not th.emu.errors
        for v in th.vehicles:
            assert not [t for _, _, t in v.statustexts if t.startswith("Lua:")]
    finally:
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.wait(10)
        for o in observers:
            o.close()
        for r in relays:
            r.close()
        th.stop()
