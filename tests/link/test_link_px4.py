"""The PX4 link (MAVSDK, OFFBOARD) against the emulator's ``--autopilot px4`` over TCP.

Truth is the emulator's vehicle: its PX4 mode, position and pump output. Speedup 4, as MAVSDK
re-sends offboard setpoints at 20 Hz wall (5 Hz simulated here).
"""

from __future__ import annotations

import asyncio
import math

import pytest

from cropduster.errors import LinkError
from cropduster.link.connect import open_vehicle
from cropduster.link.px4 import Px4Link
from cropduster.link.vehicle import LinkConfig, Setpoint
from cropduster_sim.emulator import DEFAULT_HOME
from cropduster_sim.px4 import OFFBOARD, PX4_AUTO, RETURN
from cropduster_sim.testing import M
from tests.link_helpers import read_tlog, start_emulator

SPEEDUP = 4.0


async def _airborne(th, **cfg):
    """The link to the emulator's first vehicle, prepared, armed and at 6 m."""
    link = await open_vehicle(
        LinkConfig(f"tcp:127.0.0.1:{th.addresses[0][1]}", origin=DEFAULT_HOME, speedup=SPEEDUP, **cfg)
    )
    try:
        await link.prepare()
        await link.arm_and_takeoff(6.0)
    except BaseException:
        await link.close()
        raise
    return link


def test_px4_link_arms_takes_off_flies_offboard_sprays_and_returns(tmp_path):
    th = start_emulator(tmp_path, autopilot="px4", speedup=SPEEDUP)
    v = th.vehicles[0]
    goal = Setpoint(10.0, 15.0, 6.0)  # 10 m east, 15 m north, 6 m up

    async def fly() -> None:
        link = await _airborne(th, tlog=tmp_path / "vehicle-{sysid}.tlog")
        try:
            assert isinstance(link, Px4Link)  # chosen from HEARTBEAT.autopilot = 12
            assert v.armed and v.alt > 0.8 * 6.0 - 0.3
            link.set_target(goal)
            await link.wait_state(lambda: link.offboard_active, 20, "OFFBOARD")
            await link.wait_state(lambda: math.dist(link.state.position, goal.position) < 0.5, 60, "arrival")
            assert v.px4_mode == (OFFBOARD, 0)
            assert math.hypot(v.e - goal.x_m, v.n - goal.y_m) < 0.6  # the emulator's own position
            assert abs(v.alt - goal.alt_m) < 0.5
            await link.hold()
            await link.set_spray(0.5)
            lo, hi = v._ranges[9]
            assert v.servo[9] == round((lo + hi) / 2)
            await link.finish("rtl")
            assert v.servo[9] == lo  # pump off before the return
            await link.wait_state(lambda: link.state.mode == "RETURN_TO_LAUNCH", 10, "RTL mode")
            assert v.px4_mode == (PX4_AUTO, RETURN)
        finally:
            await link.close()

    try:
        asyncio.run(fly())
    finally:
        th.stop()
    # MAVSDK's traffic, both ways, as the relay logged it (read back by pymavlink)
    rec = read_tlog(tmp_path / "vehicle-1.tlog")
    assert {1, 255} <= {m.get_srcSystem() for m in rec}
    ours = [m for m in rec if m.get_srcSystem() == 255]
    assert [m for m in ours if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    cmds = [
        (m.command, m.param1, m.param2, m.param3)
        for m in ours
        if m.get_type() in ("COMMAND_LONG", "COMMAND_INT")
    ]
    pumps = [i for i, c in enumerate(cmds) if c[0] == M.MAV_CMD_DO_SET_ACTUATOR]
    rtl = [
        i
        for i, c in enumerate(cmds)  # MAVSDK asks for AUTO.RTL by DO_SET_MODE
        if c[0] == M.MAV_CMD_DO_SET_MODE and (c[2], c[3]) == (PX4_AUTO, RETURN)
    ]
    assert cmds[pumps[-1]][1] == -1.0 and pumps[-1] < rtl[0]  # pump off before the return


KEY = bytes(range(32))


def test_px4_signing_by_the_relay_right_key_flies_wrong_key_is_obeyed_in_nothing(tmp_path):
    """MAVSDK cannot sign; the link's relay does. Right key: the vehicle takes off (auto-detected
    as PX4 through a signed probe). Wrong key: nothing reaches MAVSDK, the link says why, and
    the vehicle ignores everything it was sent."""
    th = start_emulator(tmp_path, autopilot="px4", speedup=SPEEDUP, signing_key=KEY)
    v = th.vehicles[0]
    url = f"tcp:127.0.0.1:{th.addresses[0][1]}"

    async def go() -> None:
        link = await open_vehicle(LinkConfig(url, origin=DEFAULT_HOME, speedup=SPEEDUP, signing_key=KEY))
        try:
            assert isinstance(link, Px4Link)
            await link.prepare()
            await link.arm_and_takeoff(4.0)
            assert v.armed and link.state.rejected_signature == 0
        finally:
            await link.close()
        bad = Px4Link(
            LinkConfig(
                url,
                origin=DEFAULT_HOME,
                speedup=SPEEDUP,
                autopilot="px4",
                signing_key=bytes(32),
                connect_timeout_s=3.0,
            )
        )
        try:
            with pytest.raises(LinkError, match="signature check"):
                await bad.connect()
        finally:
            await bad.close()

    try:
        asyncio.run(go())
        st = th.emu.stats()
        assert st["signing:badsig"] > 0  # the wrong key's frames, refused by the vehicle
    finally:
        th.stop()


def test_px4_link_restarts_offboard_when_the_vehicle_drops_out_of_it(tmp_path):
    """PX4 leaves OFFBOARD for HOLD when its setpoint stream pauses (COM_OF_LOSS_T: a few tens
    of ms of wall time at a speedup). While the planner still streams, the link starts OFFBOARD
    again, or the drone would hover there for the rest of the mission (seen in a CI run)."""
    from cropduster_sim.px4 import HOLD

    th = start_emulator(tmp_path, autopilot="px4", speedup=SPEEDUP)
    v = th.vehicles[0]
    goal = Setpoint(10.0, 15.0, 6.0)

    async def fly() -> None:
        link = await _airborne(th)
        try:
            link.set_target(Setpoint(0.0, 0.0, 6.0))
            await link.wait_state(lambda: v.px4_mode == (OFFBOARD, 0), 20, "OFFBOARD")
            assert v.flavour.set_px4_mode(v, PX4_AUTO, HOLD, "offboard lost (test)")
            await link.wait_state(lambda: link.state.mode == "HOLD", 10, "HOLD seen")
            link.set_target(goal)
            await link.wait_state(lambda: v.px4_mode == (OFFBOARD, 0), 20, "OFFBOARD again")
            await link.wait_state(
                lambda: math.dist(link.state.position, goal.position) < 0.5, 60, "arrival after the restart"
            )
            await link.finish("land")
        finally:
            await link.close()

    try:
        asyncio.run(fly())
    finally:
        th.stop()
    assert math.hypot(v.e - goal.x_m, v.n - goal.y_m) < 1.0  # the emulator's own position


def test_px4_link_takes_off_again_after_a_landing_commanded_from_offboard(tmp_path):
    """A refill stop: LAND from OFFBOARD, disarmed by landing. PX4 SITL then sits in OFFBOARD
    (the last mode asked for that allows arming) and denies every arm without a setpoint stream
    ("Arming denied: Resolve system health failures first"); the link commands HOLD, arms, takes
    off and starts OFFBOARD again, as it did on PX4 SITL."""
    th = start_emulator(tmp_path, autopilot="px4", speedup=SPEEDUP)
    v = th.vehicles[0]
    goal = Setpoint(8.0, -6.0, 6.0)

    async def fly() -> None:
        link = await _airborne(th)
        try:
            link.set_target(Setpoint(0.0, 0.0, 6.0))
            await link.wait_state(lambda: v.px4_mode == (OFFBOARD, 0), 20, "OFFBOARD")
            await link.finish("land")
            await link.wait_state(lambda: not link.state.armed, 60, "disarmed by landing")
            await link.wait_state(lambda: link.state.mode == "OFFBOARD", 10, "OFFBOARD on the ground")
            assert v.prearm_failure() == "Arming denied: Resolve system health failures first"
            await link.arm_and_takeoff(6.0)
            assert any("->(4, 3) " in e or e.endswith("->(4, 3)") for _, e in v.events[-12:])  # HOLD
            link.set_target(goal)
            await link.wait_state(lambda: v.px4_mode == (OFFBOARD, 0), 20, "OFFBOARD again")
            await link.wait_state(lambda: math.dist(link.state.position, goal.position) < 0.5, 60, "arrival")
            await link.finish("land")
        finally:
            await link.close()

    try:
        asyncio.run(fly())
    finally:
        th.stop()
    assert math.hypot(v.e - goal.x_m, v.n - goal.y_m) < 1.0  # the emulator's own position
