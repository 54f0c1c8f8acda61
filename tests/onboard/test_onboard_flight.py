"""The pump guard on emulated vehicles, prepared by `cropduster prepare` and measured from the
vehicle's own SERVO_OUTPUT_RAW on a second, independent connection (tests/guard_helpers.py's
Observer), on the vehicle's clock: heartbeats stopped, a mode change and a push out of the field
by another client, a second prepare that sends nothing, a corrupted upload refused.

The emulator runs at speedup 3, where the guard's CDG_TIMEOUT is its default 1.5 s
(cropduster.service.guard.guard_timeout_s); the planner here is a pymavlink client heartbeating
at 2 Hz as system 255, as `fly` does."""

from __future__ import annotations

from pathlib import Path

import pytest

from cropduster.cli.main import main
from cropduster.config import load_mission
from cropduster.link.codec import mavlink as M
from cropduster.onboard import SCRIPT_NAME, SCRIPT_PATH
from cropduster.onboard.config import OVERRIDE_S
from cropduster.onboard.ftp_codec import Op
from cropduster.service.guard import guard_timeout_s
from cropduster_sim.emulator import EmulatorConfig, EmulatorThread
from cropduster_sim.testing import Gcs, HeartbeatThread, spray_drone, take_off, wait_for
from cropduster_sim.world import emulator_config_for
from tests.guard_helpers import Observer
from tests.onboard.test_onboard_ftp import Short
from tests.service_helpers import write_mission

SPEEDUP = 3.0
GUIDED, RTL = 4, 6
PWM_ON, PWM_OFF = 1500, 1000  # spray-drone.parm: SERVO9_MIN 1000
BOUND_S = 1.5 + 0.3  # the guard's bound on a pump-off: CDG_TIMEOUT + 0.3 s


def emulator(mp: Path, workdir: Path) -> EmulatorThread:
    """The mission's four vehicles (homes at their start points), scripting in ``workdir``."""
    base = EmulatorConfig(base_port=0, speedup=SPEEDUP, boot_s=2.0, params=spray_drone(), workdir=workdir)
    th = EmulatorThread(emulator_config_for(load_mission(mp), base))
    th.start()
    return th


def prepare(mp: Path, port: int, capsys) -> tuple[int, str]:
    """`cropduster prepare` on vehicle 1; (exit code, stdout + stderr)."""
    rc = main(["prepare", str(mp), "--vehicle", f"tcp:127.0.0.1:{port}", "--speedup", str(SPEEDUP)])
    out = capsys.readouterr()
    return rc, out.out + out.err


@pytest.fixture(scope="module")
def mission(tmp_path_factory):
    return write_mission(tmp_path_factory.mktemp("guard"))


def test_prepare_uploads_once_and_a_second_prepare_sends_nothing(mission, tmp_path, capsys):
    assert guard_timeout_s(SPEEDUP) == 1.5
    th = emulator(mission, tmp_path)
    try:
        v = th.vehicles[0]
        port = th.addresses[0][1]
        rc, out = prepare(mission, port, capsys)
        assert rc == 0, out
        assert "vehicle 1" in out and "uploaded yes, rebooted yes, configured yes" in out
        assert (tmp_path / "vehicle-1" / "scripts" / SCRIPT_NAME).read_bytes() == SCRIPT_PATH.read_bytes()
        assert v.onboard.boots == 2 and v.params["SCR_ENABLE"] == 1.0
        mark = len(v.onboard.ftp.handled)
        rc, out = prepare(mission, port, capsys)
        assert rc == 0, out
        assert "uploaded no, rebooted no, configured no" in out
        again = v.onboard.ftp.handled[mark:]
        assert Op.WRITE_FILE not in again and Op.CREATE_FILE not in again and v.onboard.boots == 2
        assert not [t for _, _, t in v.statustexts if t.startswith("Lua:")] and not th.emu.errors
    finally:
        th.stop()


def test_a_corrupted_upload_is_refused_naming_the_vehicle(mission, tmp_path, capsys):
    th = emulator(mission, tmp_path)
    try:
        v = th.vehicles[0]
        v.onboard.ftp = Short(v.onboard.workdir, len(SCRIPT_PATH.read_bytes()))
        rc, out = prepare(mission, th.addresses[0][1], capsys)
        assert rc == 2
        lines = out.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(
            "cropduster: error: vehicle 1: guard script upload failed"
        )
        assert "refused" in lines[0]
        assert not (v.onboard.workdir / "scripts" / SCRIPT_NAME).exists() and v.onboard.boots == 1
    finally:
        th.stop()


def boot_s(th: EmulatorThread, v) -> float:
    """The vehicle's boot clock now (s), read on the emulator's thread."""
    return float(th.call(lambda: v.t - v.t_boot))


def pump_on(th: EmulatorThread, g: Gcs, obs: Observer) -> None:
    """Wait for the guard to report nothing held and its last override to lapse (DO_SET_SERVO
    is ignored while one holds), then DO_SET_SERVO the pump on (seen by the observer)."""
    v = th.vehicles[0]
    assert obs.wait_released(boot_s(th, v), 20)
    released = boot_s(th, v)  # the last forced-off outlives the release by OVERRIDE_S
    wait_for(lambda: boot_s(th, v) > released + 1.5 * OVERRIDE_S, 5, "the override lapsed")
    assert g.command(M.MAV_CMD_DO_SET_SERVO, 9, PWM_ON) == M.MAV_RESULT_ACCEPTED
    assert obs.wait_pwm(PWM_ON, 5)


def goto(mav, origin, x: float, y: float, alt: float = 4.0) -> None:
    """A position target at field metres (x east, y north), altitude above home, sent by the
    client of ``mav``."""
    lat, lon, _ = origin.to_geodetic(x, y, 0.0)
    mav.set_position_target_global_int_send(
        0, 1, 1, 6, 3576, int(lat * 1e7), int(lon * 1e7), alt, 0, 0, 0, 0, 0, 0, 0, 0
    )


def test_the_guard_stops_the_pump_when_heartbeats_stop_the_mode_changes_or_the_drone_leaves(
    mission, tmp_path, capsys
):
    m = load_mission(mission)
    origin = m.field.origin
    th = emulator(mission, tmp_path)
    hb = g = obs = None
    try:
        v = th.vehicles[0]
        port = th.addresses[0][1]
        rc, out = prepare(mission, port, capsys)
        assert rc == 0, out
        hb = HeartbeatThread(port, period=0.5 / SPEEDUP).start()  # the planner's 2 Hz
        g = Gcs(port, timeout=20)
        assert g.wait_heartbeat() is not None
        obs = Observer(port)
        take_off(g, alt=4.0)
        g.mav.param_set_send(1, 1, b"WPNAV_SPEED", 600.0, M.MAV_PARAM_TYPE_REAL32)
        goto(g.mav, origin, 95.0, 30.0)
        wait_for(lambda: abs(v.e - (95.0 - 15.0)) < 1.0 and abs(v.n - (30.0 - 8.0)) < 1.0, 60, "at (95, 30)")
        pump_on(th, g, obs)

        # pushed east out of the field (edge x = 120 m) at 6 m/s by another client
        t0 = boot_s(th, v)
        goto(obs.conn.mav, origin, 150.0, 30.0)
        wait_for(lambda: obs.first_at(PWM_OFF, t0) is not None, 30, "the pump off")
        t_off = obs.first_at(PWM_OFF, t0)
        wait_for(lambda: obs.pos and obs.pos[-1][0] > t_off + 0.2, 10, "positions past the pump-off")
        with obs.lock:
            before = [p for p in obs.pos if t0 <= p[0] <= t_off]
        x_at_off, _, _ = origin.to_enu(before[-1][1] / 1e7, before[-1][2] / 1e7, origin.alt_m)
        speed = before[-1][3]
        print(f"pushed out at {speed:.2f} m/s: pump off at x = {x_at_off:.2f} m (edge 120 m)")
        assert speed >= 5.5 and x_at_off < 120.0
        assert [e for _, e in v.events if e.startswith("script forced")] == [
            "script forced output 9 1500->1000"
        ]

        # back in; the planner's heartbeats stop
        goto(g.mav, origin, 95.0, 30.0)
        pump_on(th, g, obs)
        hb.stop()
        t_cut = boot_s(th, v)
        assert obs.wait_pwm(PWM_OFF, 10)
        silent = obs.first_at(PWM_OFF, t_cut) - t_cut
        last_hb = float(th.call(lambda: v.last_gcs_hb - v.t_boot))
        after_last = obs.first_at(PWM_OFF, t_cut) - last_hb
        print(f"heartbeats stopped: pump off {silent:.2f} s later ({after_last:.2f} s after the last)")
        assert 0.0 < silent <= BOUND_S
        hb.close()
        hb = HeartbeatThread(port, period=0.5 / SPEEDUP).start()

        # a mode change by another client (RC switch, failsafe)
        pump_on(th, g, obs)
        obs.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, RTL)
        wait_for(lambda: v.mode == RTL, 10, "RTL")
        t_mode = next(t for t, e in reversed(v.events) if e.startswith("mode GUIDED->RTL")) - v.t_boot
        assert obs.wait_pwm(PWM_OFF, 5)
        mode_s = obs.first_at(PWM_OFF, t_mode) - t_mode
        print(f"mode RTL: pump off {mode_s:.2f} s later")
        assert 0.0 <= mode_s <= 0.3
        assert not [t for _, _, t in v.statustexts if t.startswith("Lua:")] and not th.emu.errors
    finally:  # every client closed, also when an assertion failed (a left reader would poll forever)
        for client in (obs, g, hb):
            if client is not None:
                client.close()
        th.stop()


def test_a_vehicle_without_scripting_is_refused_naming_it(mission, tmp_path, capsys):
    base = EmulatorConfig(base_port=0, speedup=10.0, boot_s=2.0, params=spray_drone(), scripting=False)
    th = EmulatorThread(emulator_config_for(load_mission(mission), base))
    th.start()
    try:
        rc = main(
            ["prepare", str(mission), "--vehicle", f"tcp:127.0.0.1:{th.addresses[0][1]}", "--speedup", "10"]
        )
        out = capsys.readouterr()
        lines = (out.out + out.err).strip().splitlines()
        assert rc == 2 and len(lines) == 1
        assert lines[0].startswith("cropduster: error: vehicle 1: no pump guard runs")
    finally:
        th.stop()


def test_no_guard_warns_once_per_vehicle_and_sends_nothing(mission, caplog):
    import asyncio

    from cropduster.service.guard import prepare_team

    class Silent:
        """A link nothing may be sent to."""

        def send(self, msg) -> None:
            raise AssertionError("sent something")

    m = load_mission(mission)
    got = asyncio.run(prepare_team([Silent(), Silent()], m, 1.0, enabled=False))
    warned = [r.getMessage() for r in caplog.records if "without the on-board pump guard" in r.getMessage()]
    assert got == [] and [w.split(":")[0] for w in warned] == ["vehicle 1", "vehicle 2"]


def test_the_pump_level_is_sent_again_when_the_guard_lets_go():
    """An output without a function stays at the off PWM after the guard's override lapses
    (ArduCopter 4.7 SITL), and DO_SET_SERVO is ignored while it holds: the planner's level goes
    out once more after the release, once the last override has lapsed, unless the guard holds
    the pump again meanwhile."""
    import asyncio
    from types import SimpleNamespace

    from cropduster.link.ardupilot import ArduPilotLink
    from cropduster.link.vehicle import LinkConfig
    from cropduster.service.guard import GuardWatch

    lapse = LinkConfig("tcp:127.0.0.1:9").wall(1.5 * OVERRIDE_S)

    async def go(reports: tuple[int, ...]) -> tuple[list[float], list[float], int]:
        link = ArduPilotLink(LinkConfig("tcp:127.0.0.1:9"))
        sent: list[float] = []

        async def set_spray(rate: float) -> None:
            sent.append(rate)

        link.set_spray = set_spray  # type: ignore[method-assign]
        link.flying = True
        link.state = SimpleNamespace(spray_rate=0.4, armed=True)  # type: ignore[assignment]
        watch = GuardWatch(link, "vehicle 1")
        for bits in reports:
            watch._report(bits)
            await asyncio.sleep(0)
        early = list(sent)  # within the override's lapse
        await asyncio.sleep(lapse + 0.1)
        return early, sent, watch.forced

    # all well, held (mode) twice, released, all well: one resend, after the lapse
    assert asyncio.run(go((0, 4, 4, 0, 0))) == ([], [0.4], 2)
    # released, then held again before the lapse: nothing is sent
    assert asyncio.run(go((0, 4, 0, 4))) == ([], [], 2)
