"""Synthetic vehicle tlogs for the record's tests and bench: a drone's track and pump PWM written
as a real run directory writes them (TlogWriter, pymavlink-packed MAVLink 2 frames, the vehicle's
telemetry interleaved with the planner's own heartbeats)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cropduster.geo import GeoOrigin, degE7
from cropduster.link.codec import mavlink as M
from cropduster.link.codec import new_mavlink
from cropduster.link.tlog import TlogWriter

__all__ = ["TrackSample", "straight_pass", "polyline_flight", "write_vehicle_tlog"]

WALL0_S = 1_798_000_000.0  # 2026-12-23T04:26:40Z: the synthetic runs' wall clock at boot


@dataclass(frozen=True)
class TrackSample:
    """One telemetry instant: vehicle time, local ENU position and velocity, pump output PWM."""

    t_s: float
    east_m: float
    north_m: float
    up_m: float
    ve_m_s: float
    vn_m_s: float
    pwm: int


def straight_pass(
    start_en: tuple[float, float],
    heading_deg: float,
    speed_m_s: float,
    duration_s: float,
    pwm: int,
    rate_hz: float = 10.0,
    up_m: float = 4.0,
    t0_s: float = 0.0,
    pwm_off: int = 1000,
    lead_s: float = 0.0,
) -> list[TrackSample]:
    """A pass at constant speed and height from ``start_en`` along ``heading_deg`` (0 = north,
    90 = east); the pump at ``pwm`` from t0 + lead_s to the end, ``pwm_off`` before."""
    h = math.radians(heading_deg)
    ue, un = math.sin(h), math.cos(h)
    out = []
    for k in range(int(round(duration_s * rate_hz)) + 1):
        t = k / rate_hz
        out.append(
            TrackSample(
                t0_s + t,
                start_en[0] + ue * speed_m_s * t,
                start_en[1] + un * speed_m_s * t,
                up_m,
                ue * speed_m_s,
                un * speed_m_s,
                pwm if t >= lead_s else pwm_off,
            )
        )
    return out


def polyline_flight(
    legs: Sequence[tuple[tuple[float, float], int]],
    start_en: tuple[float, float],
    speed_m_s: float,
    rate_hz: float = 10.0,
    up_m: float = 4.0,
    climb_s: float = 4.0,
    pwm_off: int = 1000,
) -> list[TrackSample]:
    """A sortie: climb at ``start_en`` for ``climb_s``, fly each leg (to a point, with its pump
    PWM) at constant speed, descend for ``climb_s`` at the last point, pump off on the ground."""
    out: list[TrackSample] = []
    dt = 1.0 / rate_hz
    t = 0.0

    def add(e: float, n: float, u: float, ve: float, vn: float, pwm: int) -> None:
        """Append one sample at the current time."""
        out.append(TrackSample(round(t, 9), e, n, u, ve, vn, pwm))

    steps = max(1, int(round(climb_s * rate_hz)))
    for k in range(steps):
        add(start_en[0], start_en[1], up_m * k / steps, 0.0, 0.0, pwm_off)
        t += dt
    e, n = start_en
    for (e1, n1), pwm in legs:
        length = math.hypot(e1 - e, n1 - n)
        ue, un = ((e1 - e) / length, (n1 - n) / length) if length > 0 else (0.0, 0.0)
        for k in range(max(1, int(round(length / (speed_m_s * dt))))):
            add(
                e + ue * speed_m_s * dt * k,
                n + un * speed_m_s * dt * k,
                up_m,
                ue * speed_m_s,
                un * speed_m_s,
                pwm,
            )
            t += dt
        e, n = e1, n1
    for k in range(steps + 1):
        add(e, n, up_m * (1 - k / steps), 0.0, 0.0, pwm_off)
        t += dt
    return out


def _frame(mav: Any, msg: Any) -> bytes:
    """The bytes of ``msg`` packed by ``mav`` (a new_mavlink encoder)."""
    mav.send(msg)
    return bytes(mav.file.take())


def write_vehicle_tlog(
    path: str | Path,
    sysid: int,
    origin: GeoOrigin,
    samples: Sequence[TrackSample],
    pump_servo: int = 9,
    wind: tuple[float, float] | None = None,
    wall0_s: float = WALL0_S,
    gcs_period_s: float = 1.0,
    speedup: float = 1.0,
) -> Path:
    """``samples`` as GLOBAL_POSITION_INT + SERVO_OUTPUT_RAW (the pump on output ``pump_servo``,
    motors on 1-4), WIND (speed m/s, from deg) with each sample when given, and a GCS HEARTBEAT
    (system 255) every ``gcs_period_s``; stamped wall0_s + vehicle time / speedup (a vehicle
    running ``speedup`` times faster than the wall clock)."""
    veh, gcs = new_mavlink(sysid, 1), new_mavlink(255, 190)
    path = Path(path)
    path.unlink(missing_ok=True)
    next_gcs = -math.inf
    with TlogWriter(path) as w:
        for s in samples:
            wall = wall0_s + s.t_s / speedup
            if s.t_s >= next_gcs:
                w.write(_frame(gcs, M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)), t_s=wall)
                next_gcs = s.t_s + gcs_period_s
            lat, lon, alt = origin.to_geodetic(s.east_m, s.north_m, s.up_m)
            boot_ms = int(round(s.t_s * 1e3))
            w.write(
                _frame(
                    veh,
                    M.MAVLink_global_position_int_message(
                        boot_ms,
                        degE7(lat),
                        degE7(lon),
                        int(round(alt * 1e3)),
                        int(round(s.up_m * 1e3)),
                        int(round(s.vn_m_s * 100)),
                        int(round(s.ve_m_s * 100)),
                        0,
                        int(math.degrees(math.atan2(s.ve_m_s, s.vn_m_s)) % 360 * 100),
                    ),
                ),
                t_s=wall,
            )
            servos = [1500 if ch <= 4 else 0 for ch in range(1, 17)]
            servos[pump_servo - 1] = int(s.pwm)
            usec = int(round(s.t_s * 1e6)) & 0xFFFFFFFF
            w.write(_frame(veh, M.MAVLink_servo_output_raw_message(usec, 0, *servos)), t_s=wall)
            if wind is not None:
                w.write(_frame(veh, M.MAVLink_wind_message(wind[1], wind[0], 0.0)), t_s=wall)
    return path
