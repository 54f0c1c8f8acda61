"""A scripted pymavlink flight of one PX4 vehicle (PX4 SITL or the emulator's PX4 flavour), for
bench/px4_differential.py's ``probe``: the modes and their HEARTBEAT custom_mode, take-off and
goto timings, the OFFBOARD loss failsafe (setpoints stopped: how long, which mode, the pump),
LAND to disarmed, re-arming after the landing, and the parameter defaults the planner reads.

Timings are vehicle seconds (time_boot_ms of the vehicle's messages), so any speedup compares.
"""

from __future__ import annotations

import math
import struct
import time
from dataclasses import dataclass, field
from typing import Any

from pymavlink import mavutil

M = mavutil.mavlink
# the parameters the planner and MAVSDK read or set on PX4 (sim/params.py px4_specs)
PARAMS = (
    "MIS_TAKEOFF_ALT",
    "MPC_XY_VEL_MAX",
    "MPC_XY_CRUISE",
    "MPC_Z_VEL_MAX_UP",
    "MPC_Z_VEL_MAX_DN",
    "MPC_ACC_HOR",
    "MPC_ACC_HOR_MAX",
    "MPC_LAND_SPEED",
    "COM_OF_LOSS_T",
    "COM_OBL_RC_ACT",
    "COM_DISARM_PRFLT",
    "COM_DISARM_LAND",
    "COM_DL_LOSS_T",
    "NAV_DLL_ACT",
    "RTL_RETURN_ALT",
    "EKF2_DRAG_CTRL",
)
HOLD, OFFBOARD = (4, 3), (6, 0)
TAKEOFF_ALT_M, GOTO_N_M = 5.0, 20.0


def mode_of(custom_mode: int) -> tuple[int, int]:
    """PX4's (main, sub) of a HEARTBEAT custom_mode (main << 16 | sub << 24)."""
    return custom_mode >> 16 & 0xFF, custom_mode >> 24 & 0xFF


@dataclass
class Probe:
    """One vehicle's connection, its clock and what it said; ``run()`` flies the script."""

    conn: str
    setpoint_hz: float = 20.0  # wall, as MAVSDK streams
    c: Any = None
    t: float = math.nan  # the vehicle's clock (s), from its latest time_boot_ms
    mode: tuple[int, int] | None = None
    custom_mode: int = 0
    armed: bool = False
    alt: float = math.nan
    ned: tuple[float, float, float] = (math.nan, math.nan, math.nan)
    pump_pwm: float = math.nan
    target: tuple[float, float, float] | None = None  # the streamed local NED setpoint
    modes: list[tuple[float, int, bool]] = field(default_factory=list)  # (t, custom_mode, armed)
    texts: list[tuple[float, str]] = field(default_factory=list)
    acks: dict[int, int] = field(default_factory=dict)
    params: dict[str, float] = field(default_factory=dict)
    last_sp_t: float = math.nan
    _hb_wall: float = 0.0
    _sp_wall: float = 0.0

    # ---- the loop ------------------------------------------------------------------------
    def spin(self, until: Any = None, timeout_s: float = 60.0) -> bool:
        """Read, heartbeat and stream until ``until()`` holds (True) or ``timeout_s`` vehicle
        seconds pass (False)."""
        start = self.t
        wall_end = time.monotonic() + 10 * timeout_s + 30
        while time.monotonic() < wall_end:
            if until is not None and until():
                return True
            if not math.isnan(start) and self.t - start > timeout_s:
                return False
            now = time.monotonic()
            if now - self._hb_wall >= 1.0:
                self._hb_wall = now
                self.c.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
            if self.target is not None and now - self._sp_wall >= 1.0 / self.setpoint_hz:
                self._sp_wall = now
                n, e, d = self.target
                self.c.mav.set_position_target_local_ned_send(
                    0, self.c.target_system, 1, M.MAV_FRAME_LOCAL_NED, 0b110111111000, n, e, d,
                    0, 0, 0, 0, 0, 0, 0, 0,
                )  # fmt: skip
                self.last_sp_t = self.t
            m = self.c.recv_match(blocking=True, timeout=0.01)
            if m is not None:
                self._read(m)
        return False

    def _read(self, m: Any) -> None:
        kind = m.get_type()
        if hasattr(m, "time_boot_ms") and m.get_srcSystem() == self.c.target_system:
            self.t = m.time_boot_ms / 1000
        if kind == "HEARTBEAT" and m.autopilot == M.MAV_AUTOPILOT_PX4:
            armed = bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
            if not self.modes or (m.custom_mode, armed) != self.modes[-1][1:]:
                self.modes.append((self.t, m.custom_mode, armed))
            self.custom_mode, self.mode, self.armed = m.custom_mode, mode_of(m.custom_mode), armed
        elif kind == "STATUSTEXT":
            self.texts.append((self.t, m.text))
        elif kind == "COMMAND_ACK":
            self.acks[m.command] = m.result
        elif kind == "GLOBAL_POSITION_INT":
            self.alt = m.relative_alt / 1000
        elif kind == "LOCAL_POSITION_NED":
            self.ned = (m.x, m.y, m.z)
        elif kind == "SERVO_OUTPUT_RAW" and m.port == 0:
            self.pump_pwm = float(m.servo9_raw)
        elif kind == "PARAM_VALUE":
            name = m.param_id.split("\x00", 1)[0]
            value = m.param_value
            if m.param_type in (M.MAV_PARAM_TYPE_INT32, M.MAV_PARAM_TYPE_UINT8, M.MAV_PARAM_TYPE_INT8):
                value = float(struct.unpack("<i", struct.pack("<f", value))[0])  # PX4: ints bytewise
            self.params[name] = value

    def command(self, cmd: int, *p: float, timeout_s: float = 3.0) -> int:
        """COMMAND_LONG ``cmd``, its ACK's result (-1: none within ``timeout_s`` vehicle s)."""
        self.acks.pop(cmd, None)
        pp = [*p, *[0.0] * (7 - len(p))]
        self.c.mav.command_long_send(self.c.target_system, 1, cmd, 0, *pp)
        self.spin(lambda: cmd in self.acks, timeout_s)
        return self.acks.get(cmd, -1)

    def set_mode(self, main: int, sub: int = 0) -> int:
        return self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main, sub)

    def arm(self, on: bool = True) -> int:
        return self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1.0 if on else 0.0)

    def texts_since(self, t: float) -> str:
        return " | ".join(s for ts, s in self.texts if ts >= t)

    # ---- the script ----------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        """Connect, fly the script, return its rows (NaN where a step never happened)."""
        r: dict[str, Any] = {}
        self.c = mavutil.mavlink_connection(self.conn, source_system=245, source_component=190)
        self.c.wait_heartbeat(timeout=60)
        self.spin(lambda: self.mode is not None and not math.isnan(self.t), 10)
        r["boot_custom_mode"] = hex(self.custom_mode)
        for name in PARAMS:
            self.c.mav.param_request_read_send(self.c.target_system, 1, name.encode(), -1)
            self.spin(lambda n=name: n in self.params, 2)
        r["params"] = {n: self.params.get(n, math.nan) for n in PARAMS}
        self.c.mav.param_set_send(
            self.c.target_system, 1, b"MIS_TAKEOFF_ALT", TAKEOFF_ALT_M, M.MAV_PARAM_TYPE_REAL32
        )
        self.spin(None, 1)
        end = self.t + 120
        while self.arm() != 0 and self.t < end:  # until the estimator is ready
            self.spin(None, 1)
        t_arm = self.t
        r["arm_custom_mode"] = hex(self.custom_mode)
        r["takeoff_ack"] = self.command(
            M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, math.nan, math.nan, math.nan, math.nan
        )
        self.spin(lambda: self.alt >= 0.9 * TAKEOFF_ALT_M, 60)
        r["takeoff_90pc_s"] = self.t - t_arm
        self.spin(lambda: self.mode == HOLD, 30)
        r["takeoff_to_hold_s"] = self.t - t_arm
        r["alt_at_hold_m"] = self.alt
        n, e, d = self.ned
        self.target = (n, e, d)
        self.spin(None, 0.5)
        t0 = self.t
        r["offboard_ack"] = self.set_mode(*OFFBOARD)
        self.spin(lambda: self.mode == OFFBOARD, 5)
        r["offboard_entry_s"] = self.t - t0
        self.target = (n + GOTO_N_M, e, d)
        t0 = self.t
        self.spin(lambda: math.dist(self.ned, self.target or self.ned) < 1.0, 60)
        r["goto_20m_within_1m_s"] = self.t - t0
        self.spin(None, 2)
        r["actuator_ack"] = self.command(M.MAV_CMD_DO_SET_ACTUATOR, 1.0, *[math.nan] * 5, 0)
        self.spin(None, 1.5)
        r["pump_pwm_on_us"] = self.pump_pwm
        self._offboard_loss(r)
        self._land_and_rearm(r)
        r["modes"] = [(round(t, 2), hex(cm), a) for t, cm, a in self.modes]
        r["texts"] = [(round(t, 2), s) for t, s in self.texts]
        return r

    def _offboard_loss(self, r: dict[str, Any]) -> None:
        """Setpoints stop in OFFBOARD: the failsafe's delay, mode, texts, the pump, the
        altitude; then the stream resumes: does OFFBOARD come back by itself?"""
        self.target, t_stop = None, self.last_sp_t
        alt0 = self.alt
        self.spin(lambda: self.mode != OFFBOARD, 30)
        r["of_loss_s (last setpoint -> mode change)"] = self.t - t_stop
        t_text = next((ts for ts, s in self.texts if ts >= t_stop), math.nan)
        r["of_loss_text_s (last setpoint -> first text)"] = t_text - t_stop
        r["of_loss_mode"] = hex(self.custom_mode)
        r["of_loss_texts"] = self.texts_since(t_stop)
        self.spin(None, 1.0)
        r["of_loss_pump_pwm_1s_us"] = self.pump_pwm
        self.spin(None, 8.0)
        r["of_loss_mode_9s"] = hex(self.custom_mode)
        r["of_loss_alt_change_9s_m"] = self.alt - alt0
        r["of_loss_pump_pwm_9s_us"] = self.pump_pwm
        n, e, _ = self.ned
        self.target = (n, e, -alt0)
        self.spin(None, 3.0)
        r["of_resumed_mode_3s"] = hex(self.custom_mode)
        self.spin(lambda: abs(self.alt - alt0) < 0.5, 60)  # back at the take-off height
        self.spin(None, 2.0)
        self.command(M.MAV_CMD_DO_SET_ACTUATOR, -1.0, *[math.nan] * 5, 0)

    def _land_and_rearm(self, r: dict[str, Any]) -> None:
        """LAND from OFFBOARD (the stream stopped), time to disarmed, the mode after; arming
        again there (refused?), then after HOLD."""
        if self.mode != OFFBOARD:
            self.set_mode(*OFFBOARD)
            self.spin(lambda: self.mode == OFFBOARD, 5)
        t0 = self.t
        r["land_from_alt_m"] = self.alt
        r["land_ack"] = self.command(M.MAV_CMD_NAV_LAND, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
        self.target = None
        self.spin(lambda: not self.armed, 90)
        r["land_to_disarmed_s"] = self.t - t0
        landed = next((ts for ts, s in self.texts if ts >= t0 and "Landing detected" in s), math.nan)
        r["landing_detected_to_disarmed_s"] = self.t - landed
        r["land_mode"] = next((hex(cm) for t, cm, a in self.modes if t >= t0), "")
        self.spin(None, 2.0)
        r["after_disarm_mode"] = hex(self.custom_mode)
        t0 = self.t
        r["rearm_ack"] = self.arm()
        self.spin(None, 1.0)
        r["rearm_texts"] = self.texts_since(t0)
        r["hold_ack"] = self.set_mode(*HOLD)
        self.spin(lambda: self.mode == HOLD, 5)
        r["rearm_after_hold_ack"] = self.arm()
        self.spin(None, 1.0)
        self.arm(False)
        self.spin(None, 1.0)
