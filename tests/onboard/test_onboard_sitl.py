"""The pump guard on real ArduCopter 4.7 SITL (opt-in): uploaded by the planner's MAVLink FTP
client into SITL's scripts/ folder, loaded by a reboot, configured by PARAM_SET, and then holding
the pump output as measured on SITL's second port by an independent client.

Enabled when ARDUCOPTER_SITL names the SITL binary (its copter.parm beside it); run it inside a
private network namespace, as SITL listens on every interface::

    unshare -n bash -c 'ip link set lo up; ARDUCOPTER_SITL=/work/shared/sitl/arducopter \
        python -m pytest tests/onboard/test_onboard_sitl.py -q -s'

At speedup 1 (the guard's timeout is in SITL's seconds, the heartbeats here in wall seconds).
Measured 24 Dec 2026 on the observer's SERVO_OUTPUT_RAW (10 Hz): the announced hash equals the
planner's (ArduPilot's 32-bit Lua), an identical second upload sends nothing, the pump held on
for 5 s while all was well, went off 1.60-1.65 s after the last heartbeat (CDG_TIMEOUT 1.5 s) and
0.10-0.13 s after DO_SET_MODE LOITER (two runs); no "Lua:" error text. 76 s of wall time.
"""

from __future__ import annotations

import asyncio
import os
import time
from pathlib import Path

import pytest

from cropduster.config import load_mission
from cropduster.link.codec import connect
from cropduster.link.codec import mavlink as M
from cropduster.onboard import SCRIPT_NAME, SCRIPT_PATH
from cropduster.onboard.config import mission_guard_config, parse_announcement
from cropduster.onboard.ftp import FtpClient, FtpError
from cropduster.onboard.ftp_codec import Nak, Op, path_data
from tests.sitl_helpers import PORT, start_sitl, stop_sitl

SITL = os.environ.get("ARDUCOPTER_SITL")
ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.skipif(not SITL, reason="set ARDUCOPTER_SITL to run against real SITL")
GUIDED, LOITER = 4, 5


class PymavlinkFtp:
    """An FtpChannel over a pymavlink connection (FILE_TRANSFER_PROTOCOL from the vehicle)."""

    def __init__(self, conn) -> None:
        self.conn = conn

    def send(self, payload: bytes) -> None:
        self.conn.mav.file_transfer_protocol_send(0, self.conn.target_system, 1, list(payload))

    async def receive(self, timeout_s: float) -> bytes | None:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            m = self.conn.recv_match(type="FILE_TRANSFER_PROTOCOL", blocking=False)
            if m is not None and m.target_system == self.conn.source_system:
                return bytes(m.payload)
            await asyncio.sleep(0.005)
        return None


class Vehicle:
    """The planner's side: heartbeats as GCS 255 while ``alive``, commands, watched state."""

    def __init__(self, port: int, source_system: int = 255) -> None:
        self.conn = connect(f"tcp:127.0.0.1:{port}", source_system=source_system, source_component=190)
        assert self.conn.wait_heartbeat(timeout=30) is not None
        self.alive, self.last_hb = True, 0.0
        self.texts: list[str] = []
        self.state: dict[str, float] = {"ekf": 0, "alt": 0.0, "armed": 0, "mode": -1}
        self.servo9: list[tuple[float, int]] = []

    def pump(self, seconds: float, until=None) -> bool:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            if self.alive and time.monotonic() - self.last_hb > 0.5:
                self.conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
                self.last_hb = time.monotonic()
            m = self.conn.recv_match(blocking=True, timeout=0.05)
            if m is not None:
                self._seen(m)
            if until is not None and until():
                return True
        return False

    def _seen(self, m) -> None:
        t = m.get_type()
        if t == "STATUSTEXT":
            self.texts.append(m.text)
        elif t == "EKF_STATUS_REPORT":
            self.state["ekf"] = m.flags
        elif t == "GLOBAL_POSITION_INT":
            self.state["alt"] = m.relative_alt / 1000.0
        elif t == "HEARTBEAT" and m.get_srcSystem() == self.conn.target_system:
            self.state["armed"] = m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
            self.state["mode"] = m.custom_mode
        elif t == "SERVO_OUTPUT_RAW":
            if not self.servo9 or self.servo9[-1][1] != m.servo9_raw:
                self.servo9.append((time.monotonic(), m.servo9_raw))

    def command(self, cmd: int, *p: float) -> None:
        self.conn.mav.command_long_send(self.conn.target_system, 1, cmd, 0, *(list(p) + [0] * (7 - len(p))))

    def stream(self, *ids: int, interval_us: int = 100_000) -> None:
        for mid in ids:
            self.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, interval_us)

    def servo(self) -> int | None:
        """Output 9's PWM in the last SERVO_OUTPUT_RAW, None before one came."""
        return self.servo9[-1][1] if self.servo9 else None

    def announced(self) -> list[tuple[int, int]]:
        return [a for t in self.texts if (a := parse_announcement(t))]

    def close(self) -> None:
        self.conn.close()


def test_a_fresh_sitl_without_a_scripts_folder_gets_the_guard(tmp_path: Path):
    """As `demo --sitl` starts it (default parameters, a new folder, no scripts/): CreateFile
    there is NAK FileNotFound, CreateDirectory ACK then NAK FileExists, and the upload makes the
    folder and lands the script intact."""
    proc = start_sitl(SITL, tmp_path, speedup=1)
    try:
        v = Vehicle(PORT)
        v.pump(3)
        client = FtpClient(PymavlinkFtp(v.conn), timeout_s=1.0)

        async def probe() -> list[Nak | None]:
            naks: list[Nak | None] = []
            for op, path in (
                (Op.CREATE_FILE, "probe/x"),
                (Op.CREATE_DIRECTORY, "probe"),
                (Op.CREATE_DIRECTORY, "probe"),
            ):
                try:
                    await client.request(op, path_data(path))
                    naks.append(None)
                except FtpError as exc:
                    naks.append(exc.nak)
            return naks

        assert asyncio.run(probe()) == [Nak.FILE_NOT_FOUND, None, Nak.FILE_EXISTS]
        assert not (tmp_path / "scripts").exists()
        result = asyncio.run(client.upload(SCRIPT_PATH.read_bytes(), f"scripts/{SCRIPT_NAME}"))
        assert result.uploaded
        assert (tmp_path / "scripts" / SCRIPT_NAME).read_bytes() == SCRIPT_PATH.read_bytes()
        v.close()
    finally:
        stop_sitl(proc)


def test_the_guard_uploads_loads_and_holds_on_real_arducopter(tmp_path: Path):
    cfg = mission_guard_config(load_mission(ROOT / "missions" / "demo-field.toml"))
    (tmp_path / "scripts").mkdir()
    parm = tmp_path / "guard.parm"
    parm.write_text("SCR_ENABLE 1\n")
    proc = start_sitl(SITL, tmp_path, speedup=1, defaults=[parm])
    try:
        v = Vehicle(PORT)
        v.pump(3)
        client = FtpClient(PymavlinkFtp(v.conn), timeout_s=1.0)
        first = asyncio.run(client.upload(SCRIPT_PATH.read_bytes(), f"scripts/{SCRIPT_NAME}"))
        second = asyncio.run(client.upload(SCRIPT_PATH.read_bytes(), f"scripts/{SCRIPT_NAME}"))
        assert first.uploaded and not second.uploaded
        assert (tmp_path / "scripts" / SCRIPT_NAME).read_bytes() == SCRIPT_PATH.read_bytes()
        assert v.announced() == []  # scripts load at boot only
        v.command(M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1)
        v.pump(1)
        v.close()
        time.sleep(2)
        v = Vehicle(PORT)
        assert v.pump(15, until=lambda: v.announced())  # the defaults' configuration
        for name, value in cfg.params.items():
            v.conn.mav.param_set_send(v.conn.target_system, 1, name.encode(), value, M.MAV_PARAM_TYPE_REAL32)
            time.sleep(0.01)
        assert v.pump(5, until=lambda: v.announced()[-1] == (1, cfg.hash))

        observer = Vehicle(PORT + 2, source_system=254)  # SITL's second port: the truth
        observer.alive = False
        observer.stream(M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW)
        v.stream(
            M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_EKF_STATUS_REPORT, interval_us=200_000
        )

        def both(seconds, until=None):
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                v.pump(0.05)
                if observer.pump(0.02, until):
                    return True
            return False

        assert both(120, until=lambda: (v.state["ekf"] & 0x33F) == 0x33F and not v.state["ekf"] & 0x480)
        both(2)
        v.command(M.MAV_CMD_DO_SET_MODE, 1, GUIDED)
        both(2)
        for _ in range(20):
            v.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            both(1)
            if v.state["armed"]:
                break
        assert v.state["armed"]
        v.conn.mav.param_set_send(v.conn.target_system, 1, b"WPNAV_SPEED", 500, M.MAV_PARAM_TYPE_REAL32)
        v.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 6)
        assert both(20, until=lambda: v.state["alt"] > 5)
        origin = load_mission(ROOT / "missions" / "demo-field.toml").field.origin
        lat, lon, _ = origin.to_geodetic(100.0, 75.0, 0.0)
        v.conn.mav.set_position_target_global_int_send(
            0, v.conn.target_system, 1, 6, 3576, int(lat * 1e7), int(lon * 1e7), 6, 0, 0, 0, 0, 0, 0, 0, 0
        )
        assert both(40, until=lambda: "CDG pump released" in v.texts)
        both(3)

        v.command(M.MAV_CMD_DO_SET_SERVO, 9, 1500)  # all well: the pump runs and stays on
        assert both(3, until=lambda: observer.servo() == 1500)
        both(5)
        assert observer.servo() == 1500

        v.alive = False  # the planner falls silent
        last = v.last_hb
        assert both(4, until=lambda: observer.servo() == 1000)
        silent_s = observer.servo9[-1][0] - last
        print(f"pump off {silent_s:.2f} s after the last heartbeat")
        assert silent_s <= 1.5 + 0.3

        v.alive = True
        both(3)
        v.command(M.MAV_CMD_DO_SET_SERVO, 9, 1500)
        assert both(3, until=lambda: observer.servo() == 1500)
        t_mode = time.monotonic()
        v.command(M.MAV_CMD_DO_SET_MODE, 1, LOITER)
        assert both(2, until=lambda: observer.servo() == 1000)
        mode_s = observer.servo9[-1][0] - t_mode
        print(f"pump off {mode_s:.2f} s after DO_SET_MODE LOITER")
        assert mode_s <= 0.3
        assert not any(t.startswith("Lua:") for t in v.texts)
        observer.close()
        v.close()
    finally:
        stop_sitl(proc)
