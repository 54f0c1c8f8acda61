"""A planner that stalls and comes back: `cropduster fly` with the pump guard is stopped (SIGSTOP)
while its drones spray, longer than the vehicles' GCS failsafe, and then continued (SIGCONT), as
a swapped-out or debugger-held process is. On the vehicles: each pump that ran is off within
CDG_TIMEOUT + 0.3 s of the stop (the guard, seen on independent connections), and from the stop
until the planner has run 20 s wall past its return, no pump runs on a drone that is landed,
disarmed or in a mode other than GUIDED (the autopilot's failsafe took it: the returning planner
and its backlog of ticks must not spray it). The planner then stops cleanly (exit 0).

Speedup 3: CDG_TIMEOUT is its default 1.5 s; FS_GCS_TIMEOUT 5 s, so the 8 s wall stall (24
vehicle seconds) trips every drone's GCS failsafe."""

from __future__ import annotations

import os
import signal
import time

from cropduster_sim.consts import GUIDED
from tests import service_helpers as sh
from tests.guard_helpers import Observer
from tests.onboard.test_onboard_fly import BOUND_S, PWM_OFF, SPEEDUP, wait_spraying

STALL_WALL_S = 8.0
AFTER_WALL_S = 20.0


def test_a_stalled_planner_that_returns_never_sprays_a_drone_its_failsafe_took(tmp_path):
    mp = sh.write_mission(tmp_path, t_end=400.0, gcs_timeout=5.0)
    port = sh.free_udp_port()
    th = sh.start_world(mp, tmp_path / "emu", port, speedup=SPEEDUP)
    observers: list[Observer] = []
    proc = None
    try:
        proc = sh.start_planner(sh.fly_command(mp, th, tmp_path / "run", port, speedup=SPEEDUP))
        observers = [Observer(p, sysid=i + 1) for i, (_, p) in enumerate(th.addresses)]
        sh.wait_line(proc, "flying", timeout=120)
        wait_spraying(observers, set(), 120)
        running = [i for i, o in enumerate(observers) if (o.latest() or 0) > PWM_OFF]

        def states() -> list[tuple[int, bool, bool, float]]:
            return [(v.mode, v.landed, v.armed, v.spray_fraction) for v in th.vehicles]

        os.kill(proc.pid, signal.SIGSTOP)
        stopped = {i: float(th.call(lambda v=th.vehicles[i]: v.t - v.t_boot)) for i in running}
        bad: list[str] = []
        taken: set[int] = set()
        cont_at = time.monotonic() + STALL_WALL_S
        end = cont_at + AFTER_WALL_S
        continued = False
        while time.monotonic() < end:
            if not continued and time.monotonic() >= cont_at:
                os.kill(proc.pid, signal.SIGCONT)
                continued = True
            for i, (mode, landed, armed, flow) in enumerate(th.call(states)):
                if mode != GUIDED or landed or not armed:
                    taken.add(i)
                    if flow > 0.0:
                        bad.append(f"drone {i + 1}: pump {flow:.2f} in mode {mode}, landed {landed}")
            time.sleep(0.02)
        for i, t_stop in stopped.items():
            off = observers[i].first_at(PWM_OFF, t_stop) - t_stop
            print(f"planner stopped: drone {i + 1}'s pump off {off:.2f} s later")
            assert 0.0 < off <= BOUND_S
        print(f"drones the failsafe took: {sorted(i + 1 for i in taken)}; sprayed while taken: {bad[:5]}")
        assert taken  # the stall outlasted FS_GCS_TIMEOUT: the autopilots acted
        assert bad == []
        assert sh.stop(proc) == 0
        assert not th.emu.errors
    finally:
        if proc is not None and proc.poll() is None:
            os.kill(proc.pid, signal.SIGCONT)
            proc.kill()
            proc.wait(10)
        for o in observers:
            o.close()
        th.stop()
