"""The ArduPilot link against the emulator over real sockets (and UDP/serial hops).

Truth is the emulator: its vehicle state, its own .tlog of what it received and sent (simulated
time), and its counters. The same client code flies real ArduCopter SITL (test_link_sitl.py).
"""

from __future__ import annotations

import asyncio
import math
import socket

import pytest

from cropduster.errors import LinkError
from cropduster.link.ardupilot import MASK_POS, MASK_POS_VEL, RTL, ArduPilotLink
from cropduster.link.connect import open_vehicle
from cropduster.link.vehicle import LinkConfig, Setpoint
from cropduster_sim.emulator import DEFAULT_HOME
from cropduster_sim.testing import Gcs, M, wait_for
from tests.link_helpers import (
    SPEEDUP,
    PtyBridge,
    UdpBridge,
    emulator_tlog,
    read_tlog,
    start_emulator,
)

KEY = bytes(range(32))
ALT = 10.0


def _cfg(port: int, **kw) -> LinkConfig:
    kw.setdefault("origin", DEFAULT_HOME)
    kw.setdefault("speedup", SPEEDUP)
    return LinkConfig(f"tcp:127.0.0.1:{port}", **kw)


@pytest.fixture
def emu(tmp_path):
    th = start_emulator(tmp_path)
    yield th
    th.stop()


async def _flying(cfg: LinkConfig, alt: float = ALT) -> ArduPilotLink:
    link = await open_vehicle(cfg)
    assert isinstance(link, ArduPilotLink)
    await link.prepare()
    await link.arm_and_takeoff(alt)
    return link


def test_link_flies_the_emulator_in_guided(emu, tmp_path):
    v = emu.vehicles[0]
    goal = Setpoint(30.0, -20.0, ALT, 0.0, 0.0, 0.0)  # 30 m east, 20 m south

    async def fly() -> ArduPilotLink:
        link = await open_vehicle(_cfg(emu.addresses[0][1], tlog=tmp_path / "vehicle-{sysid}.tlog"))
        try:
            await link.prepare()
            link.set_target(goal)  # a controller may set a goal early: held back until climbing
            await link.arm_and_takeoff(ALT)
            assert v.armed and v.mode == 4
            await link.wait_state(lambda: math.dist(link.state.position, goal.position) < 0.5, 60, "arrival")
            await link.hold()
            await asyncio.sleep(3.0 / SPEEDUP)  # longer than a coast would need to show
            assert math.hypot(v.e - goal.x_m, v.n - goal.y_m) < 0.5  # emulator's own position
            assert abs(v.alt - ALT) < 0.5
            lo, hi = v.params["SERVO9_MIN"], v.params["SERVO9_MAX"]  # as the vehicle has them
            await link.set_spray(0.5)
            assert v.servo[9] == round((lo + hi) / 2)
            await link.wait_state(lambda: link.state.pump_output == v.servo[9], 5, "SERVO_OUTPUT_RAW")
            await link.set_spray(0.0)
            assert v.servo[9] == lo
            await link.set_spray(1.0)
            assert v.servo[9] == hi
            await link.finish("rtl")
            assert v.mode == RTL and v.servo[9] == lo  # pump off, then RTL
            await link.wait_state(lambda: not link.state.armed, 120, "landed and disarmed")
            assert math.hypot(v.n, v.e) < 1.0
            return link
        finally:
            await link.close()

    link = asyncio.run(fly())
    assert link.early_targets == 1 and link.sent_setpoints > 0

    # what the emulator received, in order (its own log)
    rec = emulator_tlog(tmp_path)
    from_us = [m for m in rec if m.get_srcSystem() == 255]
    sps = [m for m in from_us if m.get_type() == "SET_POSITION_TARGET_GLOBAL_INT"]
    assert sps and all(m.coordinate_frame == 6 for m in sps)
    assert {m.type_mask for m in sps} == {MASK_POS_VEL, MASK_POS}
    # no setpoint before the climb passed 80 % of the takeoff altitude (it would cancel it)
    first = rec.index(sps[0])
    alts = [m.relative_alt / 1000 for m in rec[:first] if m.get_type() == "GLOBAL_POSITION_INT"]
    assert alts and alts[-1] >= 0.8 * ALT
    # the stream ends with a position-only setpoint, exactly at the goal
    assert sps[-1].type_mask == MASK_POS
    assert abs(sps[-1].lat_int - int(round(v.home.to_geodetic(goal.x_m, goal.y_m)[0] * 1e7))) <= 1
    # modes by DO_SET_MODE (never SET_MODE), pump off (DO_SET_SERVO min) before the RTL
    cmds = [(m.command, m.param1, m.param2) for m in from_us if m.get_type() == "COMMAND_LONG"]
    assert not [m for m in from_us if m.get_type() == "SET_MODE"]
    rtl = cmds.index((M.MAV_CMD_DO_SET_MODE, 1.0, 6.0))
    servo = [c for c in cmds[:rtl] if c[0] == M.MAV_CMD_DO_SET_SERVO]
    assert servo[-1] == (M.MAV_CMD_DO_SET_SERVO, 9.0, float(v.params["SERVO9_MIN"]))
    # GCS heartbeats as system 255 at ~1 Hz simulated
    hbs = [m._timestamp for m in from_us if m.get_type() == "HEARTBEAT"]
    gaps = [b - a for a, b in zip(hbs, hbs[1:], strict=False)]
    assert len(hbs) > 10 and 0.8 < sorted(gaps)[len(gaps) // 2] < 1.3

    # our own .tlog has both directions and reads back with pymavlink
    ours = read_tlog(tmp_path / "vehicle-1.tlog")
    srcs = {m.get_srcSystem() for m in ours}
    assert {1, 255} <= srcs
    assert len([m for m in ours if m.get_type() == "SET_POSITION_TARGET_GLOBAL_INT"]) == len(sps)
    stamps = [m._timestamp for m in ours]
    assert stamps == sorted(stamps)
    mine = [m for m in ours if m.get_srcSystem() == 255]  # the vehicle may speak first (a PARAM_VALUE)
    assert mine[0].get_type() == "HEARTBEAT"  # our heartbeats from the start, before any command


def test_arming_refusals_surface_the_vehicles_texts(tmp_path):
    th = start_emulator(tmp_path, boot_s=600.0)  # the estimate never becomes ready here

    async def go() -> None:
        link = await open_vehicle(_cfg(th.addresses[0][1], arm_attempts=2, arm_retry_s=0.5))
        try:
            with pytest.raises(LinkError, match="call prepare"):
                await link.arm_and_takeoff(5.0)  # never GUIDED before the estimate
            await link.set_mode(4)
            with pytest.raises(LinkError, match=r"arming refused 2 times: .*Arm"):
                await link.arm()
            assert not th.vehicles[0].armed
        finally:
            await link.close()

    try:
        asyncio.run(go())
    finally:
        th.stop()


def test_guided_entered_before_the_estimate_still_takes_off(tmp_path):
    """SITL quirk (docs/autopilot-notes.md#ekf-readiness): GUIDED entered early
    makes NAV_TAKEOFF fail until the mode is changed away and back; the link does that once."""
    th = start_emulator(tmp_path, boot_s=4.0)

    async def go() -> None:
        link = await open_vehicle(_cfg(th.addresses[0][1]))
        try:
            await link.set_mode(4)
            assert not th.vehicles[0].ekf_ready
            await link.prepare()
            await link.arm_and_takeoff(6.0)
            assert any("re-entering GUIDED" in e for _, e in link.events)
            assert th.vehicles[0].alt > 0.8 * 6.0 - 0.5
        finally:
            await link.close()

    try:
        asyncio.run(go())
    finally:
        th.stop()


def test_watchdog_notices_a_vehicle_that_ignores_its_target(emu):
    """Another ground station switches the copter to BRAKE: our setpoints are ignored (as a
    target outside an enabled fence is), and the watchdog says so; back in GUIDED it recovers."""
    v = emu.vehicles[0]

    async def go() -> None:
        link = await _flying(_cfg(emu.addresses[0][1], watchdog_s=3.0))
        other = Gcs(emu.addresses[0][1], source_system=254)
        try:
            assert other.wait_heartbeat() is not None
            assert await asyncio.to_thread(other.set_mode, 17) == 0  # BRAKE
            link.set_target(Setpoint(60.0, 0.0, ALT))
            await link.wait_state(lambda: not link.state.progress_ok, 20, "the watchdog")
            assert abs(v.e) < 1.0  # it really did not move
            assert any("no progress" in e and "BRAKE" in e for _, e in link.events)
            await link.set_mode(4)
            await link.wait_state(lambda: link.state.progress_ok, 30, "progress again")
            assert v.e > 5.0
        finally:
            other.close()
            await link.close()

    asyncio.run(go())


def test_parameters_are_matched_by_name_among_unasked_values(emu):
    """A second client keeps changing another parameter (every client gets its PARAM_VALUE)."""

    async def go() -> None:
        link = await open_vehicle(_cfg(emu.addresses[0][1]))
        other = Gcs(emu.addresses[0][1], source_system=254)
        stop = False

        def churn() -> None:
            i = 0
            while not stop:
                other.mav.param_set_send(1, 0, b"WPNAV_SPEED", 400.0 + i % 50, M.MAV_PARAM_TYPE_REAL32)
                i += 1
                other.recv("PARAM_VALUE", timeout=0.05)

        try:
            other.wait_heartbeat()
            task = asyncio.get_running_loop().run_in_executor(None, churn)
            await asyncio.sleep(0.2)
            p = emu.vehicles[0].params
            for _ in range(5):
                assert await link.get_param("SERVO9_MAX") == p["SERVO9_MAX"]
                assert await link.get_param("SERVO9_MIN") == p["SERVO9_MIN"]
            await link.set_param("SERVO9_MAX", 1800.0)
            assert emu.vehicles[0].params["SERVO9_MAX"] == 1800.0
            assert "WPNAV_SPEED" in link.params  # the unasked ones were seen, and not confused
            stop = True
            await task
        finally:
            stop = True
            other.close()
            await link.close()

    asyncio.run(go())


def test_signing_with_the_right_key_flies(tmp_path):
    th = start_emulator(tmp_path, signing_key=KEY)

    async def go() -> None:
        link = await _flying(_cfg(th.addresses[0][1], signing_key=KEY), alt=5.0)
        try:
            assert th.vehicles[0].armed and link.state.rejected_signature == 0
        finally:
            await link.close()

    try:
        asyncio.run(go())
        st = th.emu.stats()
        assert st["signing:badsig"] == 0 and st["signing:reject_unsigned"] == 0
    finally:
        th.stop()


def test_signing_with_a_wrong_key_is_obeyed_in_nothing_and_says_so(tmp_path):
    th = start_emulator(tmp_path, signing_key=KEY)
    v = th.vehicles[0]
    wait_for(lambda: v.ekf_ready, 10, "estimate")

    async def go() -> None:
        link = ArduPilotLink(_cfg(th.addresses[0][1], signing_key=bytes(32), connect_timeout_s=3))
        try:
            with pytest.raises(LinkError, match="signature check"):
                await link.connect()
            assert link.state.rejected_signature > 0
            # commands signed with the wrong key: none is obeyed
            link.target_system = 1
            for cmd, p in ((M.MAV_CMD_DO_SET_MODE, (1, 4)), (M.MAV_CMD_COMPONENT_ARM_DISARM, (1,))):
                link.send(M.MAVLink_command_long_message(1, 1, cmd, 0, *p, *[0] * (7 - len(p))))
            await asyncio.sleep(1.0 / SPEEDUP * 5)
        finally:
            await link.close()

    try:
        asyncio.run(go())
        assert not v.armed and v.mode == 0 and v.last_gcs_hb is None
        assert th.emu.stats()["signing:badsig"] >= 3
    finally:
        th.stop()


def _transport_check(make_conn) -> None:
    """Connect over a bridge, request streams, read a parameter, command a mode; then cut the
    bridge and watch the link state go stale, and come back."""

    async def go() -> None:
        conn, bridge = await make_conn()
        link = ArduPilotLink(LinkConfig(conn, origin=DEFAULT_HOME, speedup=SPEEDUP))
        try:
            await link.connect()
            await link.prepare()
            assert await link.get_param("SERVO9_MAX") > 1000.0
            await link.set_mode(5)
            assert link.link_ok
            bridge.paused = True
            await link.wait_state(lambda: not link.link_ok, 10, "link loss seen")
            assert link.link_age_s() > link.cfg.link_timeout_s
            bridge.paused = False
            await link.wait_state(lambda: link.link_ok, 10, "link back")
        finally:
            await link.close()
            await bridge.close()

    asyncio.run(go())


def test_udpin_link(emu):
    async def make():
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:  # a free port for udpin
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        bridge = UdpBridge(emu.addresses[0][1], link_port=port)  # sends to the link first
        await bridge.start()
        return f"udpin:127.0.0.1:{port}", bridge

    _transport_check(make)


def test_udpout_link(emu):
    async def make():
        bridge = UdpBridge(emu.addresses[0][1])
        port = await bridge.start()
        return f"udpout:127.0.0.1:{port}", bridge

    _transport_check(make)


def test_serial_link_over_a_pty(emu):
    async def make():
        bridge = PtyBridge(emu.addresses[0][1])
        dev = await bridge.start()
        return f"{dev},115200", bridge

    _transport_check(make)


def test_sprayer_method_drives_ardupilots_sprayer(emu):
    """spray_method 'sprayer': the rate as SPRAY_PUMP_MIN % (SPRAY_PUMP_RATE 0: the flow does not
    follow the speed), DO_SPRAYER on/off. The pump configuration (SPRAY_ENABLE 1, SERVO9_FUNCTION
    22) is the operator's and is checked; copter.parm has neither."""
    v = emu.vehicles[0]

    async def go() -> None:
        link = await open_vehicle(_cfg(emu.addresses[0][1], spray_method="sprayer"))
        try:
            await link.set_param("SPRAY_ENABLE", 0)
            with pytest.raises(LinkError, match="SPRAY_ENABLE = 1"):
                await link.prepare()
            await link.set_param("SPRAY_ENABLE", 1)
            await link.set_param("SERVO9_FUNCTION", 0)
            with pytest.raises(LinkError, match="SERVO9_FUNCTION = 22"):
                await link.prepare()
            await link.set_param("SERVO9_FUNCTION", 22)
            await link.prepare()
            await link.arm_and_takeoff(ALT)
            link.set_target(Setpoint(200.0, 0.0, ALT, 5.0, 0.0, 0.0))
            await link.set_spray(0.5)
            assert v.sprayer_active and v.params["SPRAY_PUMP_RATE"] == 0.0
            assert v.params["SPRAY_PUMP_MIN"] == 50.0
            await link.wait_state(
                lambda: link.state.pump_output == 1500, 20, "the pump at 50 % above SPRAY_SPEED_MIN"
            )
            await link.finish("land")
            assert not v.sprayer_active and v.servo[9] == v.params["SERVO9_MIN"] and v.mode == 9
        finally:
            await link.close()

    asyncio.run(go())


def test_our_heartbeat_holds_off_the_gcs_failsafe_until_the_link_closes(emu):
    """FS_GCS_ENABLE 1 watches SYSID_MYGCS (255) heartbeats: alive while the link runs; RTL
    FS_GCS_TIMEOUT (5 s) after it stops."""
    v = emu.vehicles[0]

    async def go() -> None:
        link = await _flying(_cfg(emu.addresses[0][1]), alt=5.0)
        try:
            await link.set_param("FS_GCS_ENABLE", 1)
            await asyncio.sleep(8.0 / SPEEDUP)
            assert v.mode == 4 and not v.gcs_failsafe
        finally:
            await link.close()

    asyncio.run(go())
    last = v.last_gcs_hb  # our last heartbeat, as the vehicle saw it
    wait_for(lambda: v.mode == RTL, 20 / SPEEDUP + 5, "GCS failsafe RTL")
    assert 4.5 <= v.t - last <= 6.5  # FS_GCS_TIMEOUT 5 s (+ the poll's resolution)


def test_watchdog_is_quiet_while_a_drone_trails_a_moving_target(emu):
    """A virtual vehicle circling at 5 m/s (the drone lags it by metres): no alarm in a lap."""

    async def go() -> None:
        link = await _flying(_cfg(emu.addresses[0][1], watchdog_s=3.0))
        try:
            loop = asyncio.get_running_loop()
            t0, r, w = loop.time(), 25.0, 5.0 / 25.0
            while (t := (loop.time() - t0) * SPEEDUP) < 2 * math.pi / w:
                a = w * t
                link.set_target(
                    Setpoint(r * math.cos(a) - r, r * math.sin(a), ALT, -5.0 * math.sin(a), 5.0 * math.cos(a))
                )
                await asyncio.sleep(0.05 / SPEEDUP)
                assert link.state.progress_ok, link.events[-3:]
            assert not [e for _, e in link.events if "no progress" in e]
        finally:
            await link.close()

    asyncio.run(go())


def test_watchdog_notices_a_target_outside_an_enabled_fence(emu):
    """ArduCopter 4.7 ignores a GUIDED target outside an enabled fence without a word
    (docs/autopilot-notes.md#fence; FENCE_RADIUS 150 m on copter.parm);
    the copter stays put and the watchdog says so."""
    v = emu.vehicles[0]

    async def go() -> None:
        link = await _flying(_cfg(emu.addresses[0][1], watchdog_s=3.0))
        try:
            await link.set_param("FENCE_ENABLE", 1)
            radius = await link.get_param("FENCE_RADIUS")
            link.set_target(Setpoint(radius + 50.0, 0.0, ALT))
            await link.wait_state(lambda: not link.state.progress_ok, 20, "the watchdog")
            assert math.hypot(v.n, v.e) < 1.0 and v.mode == 4  # ignored: no move, no breach
            assert any("no progress" in e for _, e in link.events)
            link.set_target(Setpoint(20.0, 0.0, ALT))  # inside: obeyed, progress again
            await link.wait_state(lambda: link.state.progress_ok, 20, "progress again")
            assert v.e > 5.0
        finally:
            await link.close()

    asyncio.run(go())


def test_prepare_waits_out_the_real_boot_and_takes_home_as_the_origin(tmp_path):
    """The emulator's default boot is SITL's (EKF ready ~41 s after the first client, HOME_POSITION
    from ~20 s); with no field origin given, the link takes the vehicle's home."""
    th = start_emulator(tmp_path, boot_s=None, speedup=20.0)
    th_boot = th.emu.cfg.boot_s
    v = th.vehicles[0]

    async def go() -> ArduPilotLink:
        link = await open_vehicle(LinkConfig(f"tcp:127.0.0.1:{th.addresses[0][1]}", speedup=20.0))
        try:
            await link.prepare()
            assert v.ekf_ready and v.t - v.t_boot >= th_boot - 0.5
            assert link.origin.lat_deg == pytest.approx(v.home.lat_deg, abs=1e-7)
            assert link.origin.lon_deg == pytest.approx(v.home.lon_deg, abs=1e-7)
            assert math.hypot(link.state.x_m, link.state.y_m) < 0.05
            return link
        finally:
            await link.close()

    try:
        asyncio.run(go())
        assert th_boot == pytest.approx(41.0, abs=2.0)  # SITL's figure is the default
    finally:
        th.stop()


def test_link_flies_through_mavproxy_as_a_udp_router(emu, tmp_path):
    """emulator --tcp--> MAVProxy (a real router) --udpout--> our link on udpin: the deployment of
    a planner beside a ground station."""
    import subprocess
    import sys

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "MAVProxy.mavproxy",
            f"--master=tcp:127.0.0.1:{emu.addresses[0][1]}",
            f"--out=udpout:127.0.0.1:{port}",
            f"--state-basedir={tmp_path}",
            "--daemon",
            "--nowait",
            "--default-modules=link",
        ],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    v = emu.vehicles[0]

    async def go() -> None:
        link = await _flying(
            LinkConfig(
                f"udpin:127.0.0.1:{port}", origin=DEFAULT_HOME, speedup=SPEEDUP, connect_timeout_s=150.0
            ),
            alt=5.0,
        )
        try:
            link.set_target(Setpoint(10.0, 10.0, 5.0))
            await link.wait_state(lambda: math.dist(link.state.position, (10, 10, 5)) < 0.5, 60, "arrival")
            await link.hold()
            assert math.hypot(v.e - 10.0, v.n - 10.0) < 0.6
            await link.finish("land")
            assert v.mode == 9
        finally:
            await link.close()

    try:
        asyncio.run(go())
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def test_hold_stops_a_moving_stream_where_asked_instead_of_coasting(emu):
    """A position+velocity stream that stops leaves ArduCopter flying its last velocity for
    GUID_TIMEOUT (3 s; SITL ended 6.8 m past the last target at 2 m/s). ``hold`` ends the stream
    with a position-only target: the copter stops at it."""
    v = emu.vehicles[0]

    async def go() -> None:
        link = await _flying(_cfg(emu.addresses[0][1]))
        try:
            loop = asyncio.get_running_loop()
            t0 = loop.time()
            while (t := (loop.time() - t0) * SPEEDUP) < 15.0:
                link.set_target(Setpoint(2.0 * t, 0.0, ALT, 2.0, 0.0, 0.0))
                await asyncio.sleep(0.05 / SPEEDUP)
            assert v.ve > 1.5  # moving east at ~2 m/s
            stop = link.target
            await link.hold()
            await asyncio.sleep(6.0 / SPEEDUP)
            assert abs(v.e - stop.x_m) < 1.5 and abs(v.ve) < 0.3, (v.e, stop.x_m, v.ve)
        finally:
            await link.close()

    asyncio.run(go())


def test_prepare_sets_the_gcs_failsafe_and_the_end_puts_the_vehicles_own_back(emu):
    """link_loss_action 'brake': FS_GCS_ENABLE 7 and FS_GCS_TIMEOUT set (each confirmed by its
    PARAM_VALUE); a second prepare keeps the vehicle's own values to restore; before the LAND at
    the end they are back (0 and 5 s, copter.parm's), so a planner that exits changes nothing;
    the next takeoff (a refill's) sets them again."""
    v = emu.vehicles[0]

    async def go() -> None:
        link = await open_vehicle(
            _cfg(emu.addresses[0][1], link_loss_action="brake", gcs_failsafe_timeout_s=40.0)
        )
        try:
            assert (v.params["FS_GCS_ENABLE"], v.params["FS_GCS_TIMEOUT"]) == (0, 5)
            await link.prepare()
            await link.prepare()
            assert (v.params["FS_GCS_ENABLE"], v.params["FS_GCS_TIMEOUT"]) == (7, 40)
            await link.arm_and_takeoff(ALT)
            await link.finish("land")
            assert (v.params["FS_GCS_ENABLE"], v.params["FS_GCS_TIMEOUT"]) == (0, 5)
            assert v.mode == 9
            await link.wait_state(lambda: not link.state.armed, 30, "landed and disarmed")
            await link.arm_and_takeoff(ALT)  # a refill's next sortie: set again
            assert (v.params["FS_GCS_ENABLE"], v.params["FS_GCS_TIMEOUT"]) == (7, 40)
            await link.finish("land")
            assert (v.params["FS_GCS_ENABLE"], v.params["FS_GCS_TIMEOUT"]) == (0, 5)
        finally:
            await link.close()

    asyncio.run(go())


def test_a_command_never_acknowledged_is_named_in_the_error():
    link = ArduPilotLink(LinkConfig("tcp:127.0.0.1:9", origin=DEFAULT_HOME, target_system=1))
    link.send = lambda msg: None  # nothing answers

    async def silent(pred, timeout_s):
        return None

    link.wait_message = silent
    with pytest.raises(LinkError, match=r"no COMMAND_ACK for MAV_CMD_DO_SET_SERVO \(183\) after 2 "):
        asyncio.run(link.command(M.MAV_CMD_DO_SET_SERVO, 9, 1500, attempts=2))


def test_a_refused_mode_names_the_result(emu):
    async def go() -> None:
        link = await open_vehicle(_cfg(emu.addresses[0][1]))
        try:
            with pytest.raises(LinkError, match=r"mode 99 refused: MAV_RESULT_\w+ \(\d\)"):
                await link.set_mode(99)
        finally:
            await link.close()

    asyncio.run(go())


@pytest.mark.parametrize(
    ("method", "action", "speedup", "said"),
    [
        ("servo", "land", 1.0, True),  # a real vehicle: a two-way cut leaves its pump running
        ("servo", "off", 1.0, False),  # no GCS failsafe set: nothing about it to say
        ("sprayer", "land", 1.0, False),  # AC_Sprayer stops by itself
        ("servo", "land", 10.0, False),  # faster than real time: simulated, no pump to act on
    ],
)
def test_the_servo_pump_caveat_is_for_a_real_vehicle_with_a_failsafe(method, action, speedup, said):
    from cropduster.link.ardupilot_params import SERVO_PUMP_CAVEAT, servo_pump_caveat

    cfg = LinkConfig("tcp:127.0.0.1:9", spray_method=method, link_loss_action=action, speedup=speedup)
    assert servo_pump_caveat(cfg) == (SERVO_PUMP_CAVEAT if said else None)
    assert "\n" not in SERVO_PUMP_CAVEAT


def test_the_servo_pump_caveat_is_one_line_once_per_run_for_every_drone(caplog):
    """Four real-time drones with a servo pump and a GCS failsafe are prepared: the caveat is
    logged once, on one line; each drone still records its failsafe as an event."""
    from cropduster.link import ardupilot_params as ap

    class Peer:
        def __init__(self, sysid: int) -> None:
            self.cfg = LinkConfig("tcp:127.0.0.1:9", link_loss_action="land", speedup=1.0)
            self.target_system, self.events, self.params = sysid, [], {}

        async def get_param(self, name: str) -> float:
            return self.params.get(name, 0.0)

        async def set_param(self, name: str, value: float) -> None:
            self.params[name] = value

        def event(self, text: str) -> None:
            self.events.append(text)

    async def prepare_all(peers) -> None:
        for peer in peers:
            await ap.GcsFailsafe().set(peer)

    peers = [Peer(i) for i in (1, 2, 3, 4)]
    ap.warn_once.cache_clear()
    try:
        with caplog.at_level("WARNING", logger=ap.__name__):
            asyncio.run(prepare_all(peers))
    finally:
        ap.warn_once.cache_clear()
    assert [r.getMessage() for r in caplog.records] == [ap.SERVO_PUMP_CAVEAT]
    assert all(p.params == {"FS_GCS_TIMEOUT": 5.0, "FS_GCS_ENABLE": 5.0} for p in peers)
    assert all(any(e.startswith("link loss: FS_GCS_ENABLE 5") for e in p.events) for p in peers)
