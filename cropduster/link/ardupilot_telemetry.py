"""ArduPilot's telemetry as the link reads it: the vehicle's HEARTBEAT (mode, armed), position,
EKF readiness, home, servo outputs, battery, wind estimate (WIND), parameters and status texts,
each message handled by its `_on_<TYPE>` method into the link's VehicleState
(docs/autopilot-notes.md#arducopter)."""

from __future__ import annotations

import asyncio
import logging
import math
from typing import TYPE_CHECKING, Any

from cropduster.geo import GeoOrigin, from_degE7, ned_to_enu
from cropduster.link.codec import mavlink as M
from cropduster.link.vehicle import LinkConfig, VehicleState
from cropduster.weather.wind import wind_vector

__all__ = ["AUTOPILOT_NAMES", "EKF_BAD", "EKF_OK", "MODE_NAMES", "ArduPilotTelemetry", "ekf_ready"]

log = logging.getLogger("cropduster.link.ardupilot")

_SERVO_FIELDS = tuple((n, f"servo{n}_raw") for n in range(1, 17))  # SERVO_OUTPUT_RAW's outputs

MODE_NAMES = {
    0: "STABILIZE",
    2: "ALT_HOLD",
    3: "AUTO",
    4: "GUIDED",
    5: "LOITER",
    6: "RTL",
    9: "LAND",
    16: "POSHOLD",
    17: "BRAKE",
    21: "SMART_RTL",
}
EKF_OK, EKF_BAD = 0x33F, 0x480
AUTOPILOT_NAMES = {M.MAV_AUTOPILOT_ARDUPILOTMEGA: "ardupilot", M.MAV_AUTOPILOT_PX4: "px4"}
_MAX_TEXTS = 200


def ekf_ready(flags: int) -> bool:
    """EKF_STATUS_REPORT flags of a usable position estimate (all of 0x33F, none of 0x480)."""
    return (flags & EKF_OK) == EKF_OK and not flags & EKF_BAD


class ArduPilotTelemetry:
    """The telemetry handlers of ArduPilotLink (a mixin: the link owns the state they fill)."""

    cfg: LinkConfig
    state: VehicleState
    origin: GeoOrigin | None
    target_system: int | None
    target_component: int
    params: dict[str, float]
    servo_pwm: dict[int, int]
    ekf_flags: int
    home: tuple[float, float, float] | None
    flying: bool
    _hb_seen: asyncio.Event

    if TYPE_CHECKING:

        def event(self, what: str) -> None:
            """Provided by VehicleLink (declared here for the type checker only)."""

    @staticmethod
    def _is_autopilot(m: Any) -> bool:
        """A HEARTBEAT from an autopilot (not a GCS, not an invalid autopilot)."""
        return bool(m.type != M.MAV_TYPE_GCS and m.autopilot != M.MAV_AUTOPILOT_INVALID)

    def _on_HEARTBEAT(self, m: Any) -> None:  # noqa: N802
        if not self._is_autopilot(m):
            return
        s = self.state
        s.system_id = m.get_srcSystem()
        self.target_component = m.get_srcComponent()
        s.autopilot = AUTOPILOT_NAMES.get(m.autopilot, f"autopilot-{m.autopilot}")
        s.custom_mode = m.custom_mode
        s.mode = MODE_NAMES.get(m.custom_mode, str(m.custom_mode))
        armed = bool(m.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED)
        if armed != s.armed:
            self.event("armed" if armed else "disarmed")
        s.armed = armed
        if not armed:
            self.flying = False
        self._hb_seen.set()

    def _on_GLOBAL_POSITION_INT(self, m: Any) -> None:  # noqa: N802
        if self.origin is None:
            return
        lat, lon = from_degE7(m.lat), from_degE7(m.lon)
        if lat == 0.0 and lon == 0.0:
            return  # no position yet
        if not (-90.0 <= lat <= 90.0 and -180.0 <= lon <= 180.0):
            raise ValueError(f"lat, lon = {lat!r}, {lon!r}: not a position")
        s = self.state
        x, y, _ = self.origin.to_enu(lat, lon, self.origin.alt_m)
        s.x_m, s.y_m, s.alt_m = x, y, m.relative_alt / 1000.0
        s.vx_m_s, s.vy_m_s, s.vz_m_s = ned_to_enu(m.vx / 100.0, m.vy / 100.0, m.vz / 100.0)

    def _on_EKF_STATUS_REPORT(self, m: Any) -> None:  # noqa: N802
        self.ekf_flags = m.flags
        self.state.ekf_ok = ekf_ready(m.flags)

    def _on_HOME_POSITION(self, m: Any) -> None:  # noqa: N802
        self.home = (from_degE7(m.latitude), from_degE7(m.longitude), m.altitude / 1000.0)

    def _on_SERVO_OUTPUT_RAW(self, m: Any) -> None:  # noqa: N802
        if m.port != 0:
            return
        pwm = self.servo_pwm
        for n, name in _SERVO_FIELDS:
            v = getattr(m, name, None)
            if v is not None:
                pwm[n] = v
        self.state.pump_output = self.servo_pwm.get(self.cfg.pump_servo)
        self.state.pump_reports += 1

    def _on_SYS_STATUS(self, m: Any) -> None:  # noqa: N802
        if m.battery_remaining >= 0:
            self.state.battery_pct = float(m.battery_remaining)

    def _on_WIND(self, m: Any) -> None:  # noqa: N802
        """ArduCopter's wind estimate: the direction it blows from (deg) and its speed (m/s)."""
        speed, frm = float(m.speed), float(m.direction) % 360.0
        if math.isfinite(speed) and math.isfinite(frm) and speed >= 0:
            u, v = wind_vector(speed, frm)
            self.state.wind_m_s = (float(u), float(v))

    def _on_PARAM_VALUE(self, m: Any) -> None:  # noqa: N802
        self.params[m.param_id] = m.param_value

    def _on_STATUSTEXT(self, m: Any) -> None:  # noqa: N802
        texts = self.state.texts
        texts.append(m.text)
        if len(texts) > _MAX_TEXTS:
            del texts[: len(texts) - _MAX_TEXTS]
        log.info("vehicle %s: %s", self.target_system, m.text)
