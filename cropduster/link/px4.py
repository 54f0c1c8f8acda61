"""PX4 over MAVSDK (``mavsdk`` 4.x, its asyncio wrapper), flown in OFFBOARD (docs/autopilot-notes.md#px4).

MAVSDK talks to the vehicle through ``relay.FrameRelay`` (our transports and .tlog on the way).
Connect, arm, take off (NAV_TAKEOFF via MAVSDK, altitude by MIS_TAKEOFF_ALT), then the first
setpoint is set *before* OFFBOARD is started (PX4 refuses OFFBOARD without a stream; MAVSDK
re-sends the last setpoint at 20 Hz). Pump by DO_SET_ACTUATOR (−1 off … +1 full, PWM_PUMP_US;
with ``pump_calibration`` the value whose PWM the measured table gives the flow at), read back from
SERVO_OUTPUT_RAW of output ``pump_servo`` (the output given PWM_MAIN_FUNCn = 301); land or return
at the end, pump off first, the mode confirmed by HEARTBEAT. Field ENU targets become PX4 local
NED through ``cropduster.geo``, against the local frame's origin measured from simultaneous
global and local positions. Frames from the vehicle reach ``frame_listeners`` (``--gcs-out``).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from typing import Any

from cropduster.errors import LinkError
from cropduster.geo import GeoOrigin, enu_to_ned, ned_to_enu
from cropduster.link.codec import frame_payload
from cropduster.link.px4_wind import WindCovReader
from cropduster.link.relay import FrameRelay
from cropduster.link.vehicle import (
    LinkConfig,
    Setpoint,
    VehicleLink,
    check_altitude,
    check_setpoint,
    check_spray_rate,
)

SERVO_OUTPUT_RAW_ID = 36
# the pump output's PWM at DO_SET_ACTUATOR -1 and +1: PX4 SITL's pwm_out_sim range, fixed (it has
# no PWM_MAIN_MINn / MAXn), and the emulator's (docs/autopilot-notes.md, "PX4 payload")
PWM_PUMP_US = (1000.0, 2000.0)
# MAVSDK flight modes PX4 arms in for us. After a disarm PX4 returns to the last mode asked for
# that allows arming (OFFBOARD after a LAND commanded from OFFBOARD), and it refuses to arm in
# OFFBOARD without a setpoint stream ("Arming denied: Resolve system health failures first", the
# health report's "No offboard signal"): HOLD is commanded first (docs/autopilot-notes.md)
ARMS_IN = frozenset({"HOLD", "READY", "TAKEOFF"})


def servo_raw(frame: bytes, channel: int) -> int | None:
    """Output ``channel``'s PWM (µs) from a raw SERVO_OUTPUT_RAW frame of port 0, else None
    (any other message: only its header is read). MAVLink 2 trims trailing zero bytes."""
    got = frame_payload(frame)
    if got is None or got[0] != SERVO_OUTPUT_RAW_ID:
        return None
    payload = got[1]
    payload = payload.ljust(37, b"\0")  # time_usec u32, servo1..8 u16, port u8, servo9..16 u16
    if payload[20] != 0:
        return None
    at = 4 + 2 * (channel - 1) if channel <= 8 else 21 + 2 * (channel - 9)
    return int.from_bytes(payload[at : at + 2], "little")


class Px4Link(VehicleLink):
    """One PX4 vehicle through MAVSDK."""

    guided_modes = ("OFFBOARD",)  # MAVSDK's FlightMode names (docs/autopilot-notes.md#offboard)
    auto_modes = ("MISSION",)

    @property
    def write_error(self) -> str:
        """Why the relay's .tlog can no longer be written, "" while it can."""
        return self.relay.tlog.error if self.relay.tlog is not None else ""

    def __init__(self, cfg: LinkConfig) -> None:
        super().__init__(cfg)
        self.relay = FrameRelay(cfg.connection, cfg.tlog, on_vehicle=self._fresh, signing_key=cfg.signing_key)
        # raw frames received from the vehicle (the --gcs-out forward), as ArduPilotLink has them
        self.frame_listeners = self.relay.frame_listeners
        self.frame_listeners.append(self._pump_readback)
        self.frame_listeners.append(WindCovReader(self.state))  # its wind estimate (px4_wind)
        self.origin: GeoOrigin | None = cfg.origin
        self.sdk: Any = None  # mavsdk.Mavsdk (MAVSDK has no type information)
        self.system: Any = None  # the MAVSDK System of the first autopilot
        self.offboard_active = False
        self.sent_setpoints = 0
        self._local_ref: GeoOrigin | None = None  # lat/lon of PX4's local NED (0, 0)
        self._down_of_home = 0.0  # PX4 local down coordinate of home (m)
        self._local: tuple[float, float, float] | None = None

    # ---- connection and telemetry ---------------------------------------------------------
    async def connect(self) -> None:
        from mavsdk.asyncio import Configuration, Mavsdk

        url = await self.relay.start()  # LinkError if the vehicle side cannot be opened
        self.sdk = Mavsdk(Configuration.create_manual(self.cfg.system_id, self.cfg.component_id, True))
        try:
            await self.sdk.add_any_connection(url)
        except Exception as exc:
            raise LinkError(f"vehicle {self.cfg.connection}: MAVSDK: {exc}") from None
        self.system = await self.sdk.first_autopilot(self.cfg.wall(self.cfg.connect_timeout_s))
        self.state.rejected_signature = self.relay.rejected_signature
        if self.system is None:
            bad = self.relay.rejected_signature
            why = (
                (
                    f"; {bad} frames failed the MAVLink 2 signature check (wrong signing key, or "
                    "the vehicle does not sign?)"
                )
                if bad
                else ""
            )
            raise LinkError(
                f"vehicle {self.cfg.connection}: no autopilot HEARTBEAT within "
                f"{self.cfg.connect_timeout_s:g} s{why}"
            )
        from mavsdk.asyncio.plugins.action import ActionAsync
        from mavsdk.asyncio.plugins.offboard import OffboardAsync
        from mavsdk.asyncio.plugins.telemetry import TelemetryAsync

        self.telemetry = TelemetryAsync(self.system)
        self.action = ActionAsync(self.system)
        self.offboard = OffboardAsync(self.system)
        self.state.autopilot = "px4"
        self.state.system_id = await self.system.get_system_id()
        for coro in (
            self._positions(),
            self._local_positions(),
            self._armed(),
            self._modes(),
            self._texts(),
            self._stream(),
        ):
            self.spawn(coro)
        self.event(f"connected to system {self.state.system_id} (px4)")

    def _pump_readback(self, frame: bytes) -> None:
        """The pump output's PWM as PX4 reports it (SERVO_OUTPUT_RAW, streamed unasked)."""
        pwm = servo_raw(frame, self.cfg.pump_servo)
        if pwm is not None:
            self.state.pump_output = pwm
            self.state.pump_reports += 1

    def _fresh(self) -> None:  # the relay heard the vehicle
        self.state.last_telemetry_wall = time.monotonic()

    async def _positions(self) -> None:
        async for p in self.telemetry.subscribe_position():
            if self.origin is None or not math.isfinite(p.latitude_deg):
                continue
            s = self.state
            s.x_m, s.y_m, _ = self.origin.to_enu(p.latitude_deg, p.longitude_deg, self.origin.alt_m)
            s.alt_m = p.relative_altitude_m
            if self._local is not None:  # measure the local frame's origin against this fix
                n, e, d = self._local
                here = GeoOrigin(p.latitude_deg, p.longitude_deg)
                lat, lon, _ = here.to_geodetic(*ned_to_enu(-n, -e, 0.0))
                self._local_ref = GeoOrigin(lat, lon)
                self._down_of_home = d + p.relative_altitude_m

    async def _local_positions(self) -> None:
        async for pv in self.telemetry.subscribe_position_velocity_ned():
            p, v = pv.position, pv.velocity
            self._local = (p.north_m, p.east_m, p.down_m)
            s = self.state
            s.vx_m_s, s.vy_m_s, s.vz_m_s = ned_to_enu(v.north_m_s, v.east_m_s, v.down_m_s)

    async def _armed(self) -> None:
        async for armed in self.telemetry.subscribe_armed():
            if armed != self.state.armed:
                self.event("armed" if armed else "disarmed")
            self.state.armed = armed
            if not armed:
                self.flying = False

    async def _modes(self) -> None:
        async for mode in self.telemetry.subscribe_flight_mode():
            if mode.name != self.state.mode:
                self.event(f"mode {mode.name}")
                if self.offboard_active and mode.name != "OFFBOARD" and self.streaming:
                    # PX4 left OFFBOARD under us (its offboard-loss failsafe after a gap in
                    # the stream: 1 s, a few tens of ms of wall time at a speedup): the next
                    # setpoint starts OFFBOARD again, or the drone would hover there for good
                    self.offboard_active = False
                    self.event(f"OFFBOARD lost ({mode.name}): restarting it")
            self.state.mode = mode.name

    async def _texts(self) -> None:
        async for t in self.telemetry.subscribe_status_text():
            self.state.texts.append(t.text)
            del self.state.texts[:-200]

    async def close(self) -> None:
        await self.stop_tasks()
        if self.sdk is not None:
            with contextlib.suppress(Exception):
                self.sdk.destroy() if not asyncio.iscoroutinefunction(
                    self.sdk.destroy
                ) else await self.sdk.destroy()
            self.sdk = None
        await self.relay.close()

    # ---- preparation, arming, takeoff -----------------------------------------------------
    async def prepare(self) -> None:
        self._check_pump_table()
        tel = self.telemetry

        async def ready() -> bool:
            h = await tel.health()
            return bool(h.is_global_position_ok and h.is_home_position_ok and h.is_local_position_ok)

        end = time.monotonic() + self.cfg.wall(self.cfg.ekf_timeout_s)
        while not await ready():
            if time.monotonic() > end:
                raise LinkError(
                    f"vehicle {self.state.system_id}: no usable position estimate "
                    f"within {self.cfg.ekf_timeout_s:g} s"
                )
            await asyncio.sleep(0.1)
        if self.origin is None:
            home = await tel.home()
            self.origin = GeoOrigin(home.latitude_deg, home.longitude_deg, home.absolute_altitude_m)
            self.event(f"origin = home {self.origin}")
        await self.wait_state(
            lambda: self.state.position is not None and self._local_ref is not None, 10.0, "a position"
        )

    def _check_pump_table(self) -> None:
        """The pump calibration against the output's range PWM_PUMP_US: its off PWM must give
        no flow and the table's highest PWM must be reachable; else a LinkError naming them."""
        cal, (lo, hi) = self.cfg.pump_calibration, PWM_PUMP_US
        who = f"vehicle {self.state.system_id}: output {self.cfg.pump_servo}"
        if cal is not None and float(cal.flow_l_min(lo)) > 0.0:
            raise LinkError(
                f"{who} at DO_SET_ACTUATOR -1 = {lo:g} us gives {float(cal.flow_l_min(lo)):g} L/min "
                "by vehicles.flow_calibration: the off PWM must give no flow"
            )
        if cal is not None and cal.pwm_us[-1] > hi:
            raise LinkError(
                f"{who} at DO_SET_ACTUATOR +1 = {hi:g} us is below vehicles.flow_calibration's "
                f"highest PWM {cal.pwm_us[-1]:g} us: the pump cannot reach the table's top flow"
            )

    def actuator_value(self, rate: float) -> float:
        """DO_SET_ACTUATOR value (-1..1) for a pump rate 0..1: with the mission's flow calibration
        the value of the PWM the table gives that share of its highest flow at (the output spans
        PWM_PUMP_US over -1..+1), else linear (-1 off, +1 full). set_spray quantises the rate."""
        cal, (lo, hi) = self.cfg.pump_calibration, PWM_PUMP_US
        if not (math.isfinite(rate) and 0.0 <= rate <= 1.0):
            raise ValueError(f"pump level = {rate!r}: must be in [0, 1]")
        if cal is None:
            return -1.0 + 2.0 * rate
        return -1.0 + 2.0 * (cal.pwm_for_level(rate, lo) - lo) / (hi - lo)

    async def arm_and_takeoff(self, alt_m: float) -> None:
        from mavsdk.asyncio.plugins.action import ActionError

        alt_m = check_altitude(alt_m)
        act = self.action
        await act.set_takeoff_altitude(float(alt_m))
        await self._hold_to_arm()
        refusals: list[str] = []
        for attempt in range(self.cfg.arm_attempts):
            mark = len(self.state.texts)
            try:
                await act.arm()
                break
            except ActionError as exc:
                refusals.append(f"{exc}: " + " | ".join(self.state.texts[mark:]))
                if attempt == self.cfg.arm_attempts - 1:
                    raise LinkError(
                        f"vehicle {self.state.system_id}: arming refused: {' ; '.join(refusals)}"
                    ) from None
                await asyncio.sleep(self.cfg.wall(self.cfg.arm_retry_s))
        try:
            await act.takeoff()
        except ActionError as exc:
            raise LinkError(f"vehicle {self.state.system_id}: takeoff refused: {exc}") from None
        climb = self.cfg.takeoff_fraction * alt_m
        await self.wait_state(
            lambda: (self.state.alt_m or 0.0) >= climb,
            self.cfg.takeoff_timeout_s,
            f"the climb past {climb:.1f} m",
        )
        self.flying = True
        self.event(f"takeoff to {alt_m:g} m under way")

    async def _hold_to_arm(self) -> None:
        """HOLD commanded and confirmed by HEARTBEAT when the vehicle sits in a mode PX4 will
        not arm in for us (ARMS_IN), as after a landing commanded from OFFBOARD."""
        from mavsdk.asyncio.plugins.action import ActionError

        if self.state.mode in ARMS_IN:
            return
        self.event(f"HOLD before arming (in {self.state.mode})")
        try:
            await self.action.hold()
        except ActionError as exc:
            raise LinkError(f"vehicle {self.state.system_id}: HOLD refused: {exc}") from None
        await self.wait_state(
            lambda: self.state.mode == "HOLD",
            self.cfg.command_timeout_s * self.cfg.command_attempts,
            "mode HOLD",
        )

    # ---- setpoints ------------------------------------------------------------------------
    def set_target(self, sp: Setpoint) -> None:
        self.target = check_setpoint(sp)
        self.streaming = True

    def local_ned(self, sp: Setpoint) -> tuple[float, float, float]:
        """A field-frame setpoint in PX4's local NED frame (metres)."""
        if self.origin is None or self._local_ref is None:  # both are set by prepare()
            raise LinkError("a setpoint before prepare(): no origin or local frame yet")
        lat, lon, _ = self.origin.to_geodetic(sp.x_m, sp.y_m, 0.0)
        e, n, _ = self._local_ref.to_enu(lat, lon, self._local_ref.alt_m)
        return n, e, self._down_of_home - sp.alt_m

    async def _send(self, sp: Setpoint, with_velocity: bool) -> None:
        from mavsdk.asyncio.plugins.offboard import PositionNedYaw, VelocityNedYaw

        off = self.offboard
        n, e, d = self.local_ned(sp)
        vn, ve, vd = enu_to_ned(sp.vx_m_s, sp.vy_m_s, sp.vz_m_s)
        yaw = math.degrees(math.atan2(ve, vn)) if math.hypot(vn, ve) > 0.5 else 0.0
        if with_velocity:
            await off.set_position_velocity_ned(PositionNedYaw(n, e, d, yaw), VelocityNedYaw(vn, ve, vd, yaw))
        else:
            await off.set_position_ned(PositionNedYaw(n, e, d, yaw))
        self.sent_setpoints += 1
        if not self.offboard_active:  # set first, then start: PX4 needs the stream running
            await off.start()
            self.offboard_active = True
            self.event("OFFBOARD started")

    async def _stream(self) -> None:
        period = self.cfg.wall(1.0 / self.cfg.setpoint_hz)
        while True:
            if self.streaming and self.flying and self.target is not None and self._local_ref is not None:
                try:
                    await self._send(self.target, True)
                except Exception as exc:  # keep streaming; the controller sees the state
                    self.event(f"setpoint failed: {exc}")
            await asyncio.sleep(period)

    async def _hold_at(self, sp: Setpoint) -> None:
        await self._send(sp, False)  # MAVSDK keeps re-sending it: PX4 holds there

    # ---- spraying and the end -------------------------------------------------------------
    async def set_spray(self, rate: float) -> None:
        from mavsdk.asyncio.plugins.action import ActionError

        rate = check_spray_rate(rate)
        value = self.actuator_value(rate)
        try:
            await self.action.set_actuator(self.cfg.pump_actuator, value)
        except ActionError as exc:
            raise LinkError(
                f"vehicle {self.state.system_id}: DO_SET_ACTUATOR "
                f"{self.cfg.pump_actuator} {value:g} refused: {exc}"
            ) from None
        if rate != self.state.spray_rate:
            self.event(f"spray {rate:.3f} (DO_SET_ACTUATOR {value:+.3f})")
        self.state.spray_rate = float(rate)

    async def _end_flight(self, at_end: str) -> None:
        from mavsdk.asyncio.plugins.action import ActionError

        act = self.action
        try:
            await (act.return_to_launch() if at_end == "rtl" else act.land())
        except ActionError as exc:
            raise LinkError(f"vehicle {self.state.system_id}: {at_end.upper()} refused: {exc}") from None
        self.offboard_active = False  # the next flight's first setpoint starts OFFBOARD again
        mode = "RETURN_TO_LAUNCH" if at_end == "rtl" else "LAND"  # confirmed by HEARTBEAT
        await self.wait_state(
            lambda: self.state.mode == mode,
            self.cfg.command_timeout_s * self.cfg.command_attempts,
            f"mode {mode}",
        )
