"""ArduPilot (ArduCopter 4.x) over MAVLink 2, flown in GUIDED as real ArduCopter wants it
(docs/autopilot-notes.md#arducopter).

- GCS heartbeat every ``heartbeat_s`` as ``system_id`` (255 = SYSID_MYGCS, so its GCS failsafe
  watches us); the streams the link needs are requested (ArduCopter sends only HEARTBEAT unasked).
- GUIDED only after EKF_STATUS_REPORT shows 0x33F and none of 0x480 (a GUIDED entered earlier makes
  NAV_TAKEOFF fail until the mode is changed away and back).
- Modes by MAV_CMD_DO_SET_MODE, each confirmed by HEARTBEAT (SET_MODE gets no ACK on 4.7).
- Arming retried, PreArm/Arm texts surfaced; NAV_TAKEOFF right after arming (DISARM_DELAY is
  10 s), and no setpoint until the climb passes ``takeoff_fraction`` of the altitude: an earlier
  target cancels the takeoff on real ArduCopter.
- Setpoints: SET_POSITION_TARGET_GLOBAL_INT, frame 6, type_mask 3520 (position + velocity
  feed-forward) at ``setpoint_hz``; ``hold`` ends with a position-only target (3576), since a
  stopped position+velocity stream coasts on its velocity for GUID_TIMEOUT (3 s).
- A progress watchdog (cropduster/link/progress.py): a target outside an enabled fence is
  silently ignored by ArduCopter.
- PARAM_VALUEs also arrive unasked: replies are matched by name.
- Pump: DO_SET_SERVO on ``pump_servo``, PWM scaled between its SERVOn_MIN and SERVOn_MAX read
  from the vehicle, or with ``pump_calibration`` the PWM the measured table gives the flow at
  (checked against SERVOn_MIN/MAX: the off PWM must give no flow); or AC_Sprayer
  (``spray_method`` "sprayer": DO_SPRAYER on/off, the rate as SPRAY_PUMP_MIN % with
  SPRAY_PUMP_RATE 0, so the flow is the rate whatever the speed, and the sprayer stops by itself
  below SPRAY_SPEED_MIN and when DO_SPRAYER is off); off before RTL/LAND.
- Link loss (``link_loss_action``): prepare() sets the GCS failsafe and the end of a flight puts
  the vehicle's own values back before RTL/LAND, so a planner that exits does not turn the
  vehicle's return into a landing; the next takeoff (after a refill) sets them again
  (cropduster/link/ardupilot_params.py, with the sprayer's checks).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time
from collections.abc import Callable
from typing import Any

from cropduster.errors import LinkError
from cropduster.geo import GeoOrigin, degE7, enu_to_ned
from cropduster.link.ardupilot_params import GcsFailsafe, ParamExchange, prepare_sprayer, pump_range
from cropduster.link.ardupilot_telemetry import (
    EKF_OK,
    MODE_NAMES,
    ArduPilotTelemetry,
)
from cropduster.link.codec import (
    FrameParser,
    SigningConfig,
    command_name,
    message_name,
    new_mavlink,
    result_name,
    setup_signing,
)
from cropduster.link.codec import mavlink as M
from cropduster.link.progress import ProgressWatch
from cropduster.link.tlog import VehicleTlog
from cropduster.link.transport import make_transport, parse_connection
from cropduster.link.vehicle import (
    LinkConfig,
    Setpoint,
    VehicleLink,
    check_altitude,
    check_setpoint,
    check_spray_rate,
)

log = logging.getLogger(__name__)

GUIDED, LOITER, RTL, LAND = 4, 5, 6, 9
MASK_POS_VEL = 3520  # position + velocity feed-forward (bits mean "ignore")
MASK_POS = 3576
FRAME_REL_HOME = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT  # 6
STREAMS = (  # what the link needs (each has a handler), requested by SET_MESSAGE_INTERVAL
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    M.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
    M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
    M.MAVLINK_MSG_ID_SYS_STATUS,
    M.MAVLINK_MSG_ID_WIND,
)
# Hz at most: the battery, nothing to steer by; the wind estimate (cropduster.weather.aim)
SLOW_STREAMS = {M.MAVLINK_MSG_ID_SYS_STATUS: 1.0, M.MAVLINK_MSG_ID_WIND: 1.0}
# Hz at least, for the as-applied record: the pump level it sums to 50 ms, and the track it sweeps
# (at 5 Hz the linear track between fixes put rim cells of a turning drone's swath 5-9 % off)
RECORD_STREAMS = {M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 20.0, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 20.0}


class ArduPilotLink(ArduPilotTelemetry, ParamExchange, VehicleLink):
    """One ArduCopter over one connection string (see ``cropduster.link.transport``)."""

    def __init__(self, cfg: LinkConfig) -> None:
        super().__init__(cfg)
        self.endpoint = parse_connection(cfg.connection)
        self.mav = new_mavlink(cfg.system_id, cfg.component_id)
        if cfg.signing_key is not None:
            setup_signing(self.mav, SigningConfig(bytes(cfg.signing_key)))
        self.parser = FrameParser(self.mav)
        self.transport = make_transport(self.endpoint, self._on_bytes)
        self.tlog = VehicleTlog(cfg.tlog, cfg.target_system) if cfg.tlog is not None else None
        self.origin: GeoOrigin | None = cfg.origin
        self.target_system: int | None = cfg.target_system
        self.target_component = 1
        self.params: dict[str, float] = {}
        self.servo_pwm: dict[int, int] = {}
        self.ekf_flags = 0
        self.home: tuple[float, float, float] | None = None  # lat, lon, AMSL alt
        self.sent_setpoints = 0
        self.setpoint_hz = cfg.setpoint_hz  # may be changed while streaming (bench/setpoint_rate.py)
        self.handler_errors = 0  # telemetry frames whose values could not be used
        self.early_targets = 0  # targets set before the climb was under way (held back)
        self._waiters: list[tuple[Callable[[Any], bool], asyncio.Future[Any]]] = []
        self._pwm_range: tuple[int, int] | None = None
        self._progress = ProgressWatch(
            cfg.watchdog_s, cfg.watchdog_min_progress_m, cfg.arrive_radius_m, cfg.speedup
        )
        self._hb_seen = asyncio.Event()
        self._pump_pct: int | None = None  # SPRAY_PUMP_MIN as last confirmed (sprayer)
        self._gcs_failsafe = GcsFailsafe()  # the mission's, set at prepare; the vehicle's put back
        self.frame_listeners: list[Callable[[bytes], None]] = []  # raw frames received (GCS forward)

    # ---- plumbing -------------------------------------------------------------------------
    def send(self, msg: M.MAVLink_message) -> None:
        """Encode (and sign) ``msg``, send it, and log the frame."""
        self.mav.send(msg)
        data = self.mav.file.take()
        self.transport.send(data)
        self._log(data)

    def _log(self, frame: bytes) -> None:
        if self.tlog is not None:
            self.tlog.write(frame)

    def _on_bytes(self, data: bytes) -> None:
        for m in self.parser.feed(data):
            buf = m.get_msgbuf()
            if buf[0] == 0xFD and buf[2] & M.MAVLINK_IFLAG_SIGNED:
                self.state.signed_frames += 1
            self._log(buf)
            for listener in self.frame_listeners:
                listener(m.get_msgbuf())
            self._dispatch(m)
        self.state.rejected_signature = self.parser.stats.bad["signature"]

    def _dispatch(self, m: M.MAVLink_message) -> None:
        kind = m.get_type()
        src = m.get_srcSystem()
        if kind == "HEARTBEAT" and self.target_system is None and self._is_autopilot(m):
            self.target_system = src
            if self.tlog is not None:
                self.tlog.known(src)
        if src != self.target_system:
            return
        self.state.last_telemetry_wall = time.monotonic()
        handler = getattr(self, "_on_" + kind, None)
        if handler is not None:
            try:
                handler(m)
            except Exception as exc:  # an odd value in a valid frame must not stop the link
                self.handler_errors += 1
                log.warning("vehicle %s: %s not understood: %r (%s)", src, kind, m, exc)
        if self._waiters:
            for pred, fut in list(self._waiters):
                if not fut.done() and pred(m):
                    fut.set_result(m)

    async def wait_message(self, pred: Callable[[Any], bool], timeout_s: float, floor_s: float = 0.0) -> Any:
        """The next message satisfying ``pred`` within ``timeout_s`` vehicle seconds (and at
        least ``floor_s`` wall seconds), else None."""
        fut = asyncio.get_running_loop().create_future()
        entry = (pred, fut)
        self._waiters.append(entry)
        try:
            return await asyncio.wait_for(fut, max(self.cfg.wall(timeout_s), floor_s))
        except TimeoutError:
            return None
        finally:
            self._waiters.remove(entry)

    @property
    def write_error(self) -> str:
        """Why the .tlog can no longer be written, "" while it can (VehicleLink.write_error)."""
        return self.tlog.error if self.tlog is not None else ""

    def home_m(self) -> tuple[float, float] | None:
        """HOME_POSITION in field metres, None before the vehicle reported it."""
        if self.home is None or self.origin is None:
            return None
        x, y, _ = self.origin.to_enu(self.home[0], self.home[1], self.origin.alt_m)
        return float(x), float(y)

    # ---- connection -----------------------------------------------------------------------
    async def connect(self) -> None:
        await self.transport.open()
        self.spawn(self._heartbeats())
        try:
            await asyncio.wait_for(self._hb_seen.wait(), self.cfg.wall(self.cfg.connect_timeout_s))
        except TimeoutError:
            why = "no autopilot HEARTBEAT"
            bad = self.state.rejected_signature
            if bad:
                why += (
                    f"; {bad} frames failed the MAVLink 2 signature check "
                    "(wrong signing key, or the vehicle does not sign?)"
                )
            elif self.parser.stats.frames:
                why += f" ({self.parser.stats.frames} frames from other systems)"
            raise LinkError(
                f"vehicle {self.endpoint}: {why} within {self.cfg.connect_timeout_s:g} s"
            ) from None
        self.spawn(self._stream())
        self.event(f"connected to system {self.target_system} ({self.state.autopilot})")

    async def _heartbeats(self) -> None:
        while True:
            self.send(
                M.MAVLink_heartbeat_message(
                    M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, M.MAV_STATE_ACTIVE, 3
                )
            )
            await asyncio.sleep(self.cfg.wall(self.cfg.heartbeat_s))

    async def close(self) -> None:
        await self.stop_tasks()
        with contextlib.suppress(Exception):
            await self.transport.close()
        if self.tlog is not None:
            self.tlog.close()

    # ---- commands and parameters ----------------------------------------------------------
    async def command(self, cmd: int, *params: float, attempts: int | None = None) -> int:
        """COMMAND_LONG until its COMMAND_ACK (retried, confirmation counted up); the result."""
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        n = self.cfg.command_attempts if attempts is None else attempts
        for confirmation in range(n):
            self.send(
                M.MAVLink_command_long_message(
                    self.target_system, self.target_component, cmd, confirmation, *p
                )
            )
            ack = await self.wait_message(
                lambda m: (
                    m.get_type() == "COMMAND_ACK"
                    and m.command == cmd
                    and m.result != M.MAV_RESULT_IN_PROGRESS
                ),
                self.cfg.command_timeout_s,
            )
            if ack is not None:
                return int(ack.result)
        raise LinkError(
            f"vehicle {self.target_system}: no COMMAND_ACK for {command_name(cmd)} after {n} attempts"
        )

    async def set_mode(self, mode: int) -> None:
        """MAV_CMD_DO_SET_MODE, then wait for a HEARTBEAT showing ``mode``."""
        name = MODE_NAMES.get(mode, str(mode))
        for _ in range(self.cfg.command_attempts):
            result = await self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode)
            if result != M.MAV_RESULT_ACCEPTED:
                raise LinkError(
                    f"vehicle {self.target_system}: mode {name} refused: "
                    f"{result_name(result)}{self.recent_texts()}"
                )
            if self.state.custom_mode == mode:
                return
            hb = await self.wait_message(
                lambda m: m.get_type() == "HEARTBEAT" and self._is_autopilot(m) and m.custom_mode == mode,
                max(1.5 * self.cfg.heartbeat_s, 2.0),
            )
            if hb is not None:
                self.event(f"mode {name}")
                return
        raise LinkError(f"vehicle {self.target_system}: mode {name} accepted but never shown in a HEARTBEAT")

    # ---- preparation, arming, takeoff -----------------------------------------------------
    async def prepare(self) -> None:
        for mid in STREAMS:
            hz = max(min(self.cfg.stream_hz, SLOW_STREAMS.get(mid, math.inf)), RECORD_STREAMS.get(mid, 0.0))
            r = await self.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 1e6 / hz)
            if r != M.MAV_RESULT_ACCEPTED:
                raise LinkError(
                    f"vehicle {self.target_system}: stream of {message_name(mid)} refused: {result_name(r)}"
                )
        await self.wait_state(
            lambda: self.state.ekf_ok,
            self.cfg.ekf_timeout_s,
            f"a usable position estimate (EKF flags 0x{EKF_OK:X}, now 0x{self.ekf_flags:X})",
        )
        if self.home is None:  # the origin when none is given; checked against the field
            await self.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION)
        if self.origin is None:
            await self.wait_state(lambda: self.home is not None, 10.0, "HOME_POSITION")
            if self.home is None:  # wait_state returns only once it is set
                raise LinkError(f"vehicle {self.target_system}: no HOME_POSITION")
            self.origin = GeoOrigin(*self.home)
            self.event(f"origin = home {self.home}")
        await self.wait_state(lambda: self.state.position is not None, 10.0, "a position")
        n = self.cfg.pump_servo
        self._pwm_range = await pump_range(self, n)  # SERVOn_MIN/MAX, checked with the calibration
        if self.cfg.spray_method == "sprayer":
            await prepare_sprayer(self, n)
        await self._gcs_failsafe.set(self)

    async def arm(self) -> None:
        """Arm, retrying refusals; LinkError with the vehicle's PreArm/Arm texts if it never does."""
        refusals: list[str] = []
        for _ in range(self.cfg.arm_attempts):
            mark = len(self.state.texts)
            result = await self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
            if result == M.MAV_RESULT_ACCEPTED:
                await self.wait_state(lambda: self.state.armed, 3.0, "armed in a HEARTBEAT")
                return
            await asyncio.sleep(self.cfg.wall(0.3))  # texts follow the ACK
            said = [t for t in self.state.texts[mark:] if t.startswith(("PreArm", "Arm"))]
            refusals.extend(said)
            self.event(f"arming refused ({result_name(result)}): {' | '.join(said) or 'no text'}")
            await asyncio.sleep(self.cfg.wall(self.cfg.arm_retry_s))
        uniq = list(dict.fromkeys(refusals))
        raise LinkError(
            f"vehicle {self.target_system}: arming refused "
            f"{self.cfg.arm_attempts} times: {' | '.join(uniq) or 'no reason given'}"
        )

    async def arm_and_takeoff(self, alt_m: float) -> None:
        alt_m = check_altitude(alt_m)
        if not self.state.ekf_ok:  # GUIDED before the estimate makes NAV_TAKEOFF fail
            raise LinkError(
                f"vehicle {self.target_system}: no usable position estimate yet "
                f"(EKF flags 0x{self.ekf_flags:X}): call prepare() first"
            )
        if self._pwm_range is not None and not self._gcs_failsafe.saved:
            await self._gcs_failsafe.set(self)  # put back by the last flight's end (a refill)
        await self.set_mode(GUIDED)
        for attempt in range(2):
            if not self.state.armed:
                await self.arm()
            # NAV_TAKEOFF at once: an armed copter left on the ground disarms after DISARM_DELAY
            result = await self.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt_m)
            if result == M.MAV_RESULT_ACCEPTED:
                break
            if attempt == 0 and result == M.MAV_RESULT_FAILED:
                # GUIDED entered before the estimate: change mode away and back (SITL quirk)
                self.event("takeoff failed: re-entering GUIDED")
                await self.set_mode(LOITER)
                await self.set_mode(GUIDED)
                continue
            raise LinkError(
                f"vehicle {self.target_system}: takeoff refused: {result_name(result)}{self.recent_texts()}"
            )
        climb = self.cfg.takeoff_fraction * alt_m

        def climbing() -> bool:
            if not self.state.armed:
                raise LinkError(f"vehicle {self.target_system}: disarmed during takeoff{self.recent_texts()}")
            return (self.state.alt_m or 0.0) >= climb

        await self.wait_state(climbing, self.cfg.takeoff_timeout_s, f"the climb past {climb:.1f} m")
        self.flying = True
        self.event(f"takeoff to {alt_m:g} m under way")

    # ---- setpoints and the progress watchdog ----------------------------------------------
    def set_target(self, sp: Setpoint) -> None:
        self.target = check_setpoint(sp)
        self.streaming = True
        if not self.flying:
            self.early_targets += 1  # held back: an early target would cancel the takeoff

    def _setpoint_message(self, sp: Setpoint, mask: int) -> M.MAVLink_message:
        if self.origin is None:  # set by prepare(), before any setpoint
            raise LinkError(f"vehicle {self.target_system}: a setpoint before prepare(): no origin yet")
        lat, lon, _ = self.origin.to_geodetic(sp.x_m, sp.y_m, 0.0)
        vn, ve, vd = enu_to_ned(sp.vx_m_s, sp.vy_m_s, sp.vz_m_s)
        return M.MAVLink_set_position_target_global_int_message(
            0,
            self.target_system,
            self.target_component,
            FRAME_REL_HOME,
            mask,
            degE7(lat),
            degE7(lon),
            sp.alt_m,
            vn,
            ve,
            vd,
            0,
            0,
            0,
            0,
            0,
        )

    def _send_setpoint(self, sp: Setpoint, mask: int) -> None:
        self.send(self._setpoint_message(sp, mask))
        self.sent_setpoints += 1

    async def _stream(self) -> None:
        while True:
            if self.streaming and self.flying and self.target is not None:
                self._send_setpoint(self.target, MASK_POS_VEL)
            self._check_progress()
            await asyncio.sleep(self.cfg.wall(1.0 / self.setpoint_hz))

    def _check_progress(self) -> None:
        """The progress watchdog's verdict, when one is due (cropduster/link/progress.py)."""
        s, tgt = self.state, self.target
        pos = s.position
        if not (self.flying and tgt is not None and pos is not None):
            self._progress.reset()
            return
        verdict = self._progress.check(pos, tgt.position, s.mode, time.monotonic())
        if verdict is not None:
            self._set_progress(*verdict)

    def _set_progress(self, ok: bool, why: str) -> None:
        if ok != self.state.progress_ok:
            self.event(("progress resumed: " if ok else "no progress: ") + why)
            (log.info if ok else log.warning)("vehicle %s: %s", self.target_system, why)
        self.state.progress_ok = ok

    async def _hold_at(self, sp: Setpoint) -> None:
        self._progress.reset()
        for _ in range(2):  # twice, a setpoint period apart, against a lost frame
            self._send_setpoint(sp, MASK_POS)
            await asyncio.sleep(self.cfg.wall(1.0 / self.setpoint_hz))

    # ---- spraying and the end -------------------------------------------------------------
    def pump_pwm(self, rate: float) -> int:
        """PWM (µs) for a pump rate 0..1: by the mission's flow calibration when it has one (the
        PWM of that share of its highest flow), else linear between SERVOn_MIN and SERVOn_MAX."""
        if self._pwm_range is None:
            raise LinkError(f"vehicle {self.target_system}: pump range unknown (call prepare())")
        lo, hi = self._pwm_range
        cal = self.cfg.pump_calibration
        return int(round(cal.pwm_for_level(rate, lo) if cal is not None else lo + rate * (hi - lo)))

    async def set_spray(self, rate: float) -> None:
        rate = check_spray_rate(rate)
        if self.cfg.spray_method == "sprayer":
            pct = int(round(100.0 * rate))  # SPRAY_PUMP_MIN is whole percent
            if pct > 0 and pct != self._pump_pct:
                self._pump_pct = None  # unknown until confirmed
                await self.set_param("SPRAY_PUMP_MIN", float(pct))
                self._pump_pct = pct
            result = await self.command(M.MAV_CMD_DO_SPRAYER, 1 if pct > 0 else 0)
            what = f"DO_SPRAYER {'on at ' + str(pct) + ' %' if pct > 0 else 'off'}"
        else:
            pwm = self.pump_pwm(rate)
            result = await self.command(M.MAV_CMD_DO_SET_SERVO, self.cfg.pump_servo, pwm)
            what = f"DO_SET_SERVO {self.cfg.pump_servo} {pwm}"
        if result != M.MAV_RESULT_ACCEPTED:
            raise LinkError(
                f"vehicle {self.target_system}: {what} refused: {result_name(result)}{self.recent_texts()}"
            )
        if rate != self.state.spray_rate:
            self.event(f"spray {rate:.3f} ({what})")
        self.state.spray_rate = float(rate)

    async def _end_flight(self, at_end: str) -> None:
        await self._gcs_failsafe.restore(self)
        await self.set_mode(RTL if at_end == "rtl" else LAND)
