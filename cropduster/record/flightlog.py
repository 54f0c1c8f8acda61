"""One drone's flight as its ``vehicle-<sysid>.tlog`` recorded it: positions (GLOBAL_POSITION_INT),
the pump output's PWM (SERVO_OUTPUT_RAW), and the wind where the vehicle sends WIND.

The tlog is split record by record (8-byte big-endian microsecond stamp + one raw frame, the
format of cropduster.link.tlog); only frames from the vehicle itself (source system = sysid) of
the three message ids are decoded, by cropduster.link.codec.FrameParser (CRC checked). Times are
the vehicle's own (time_boot_ms, time_usec), so a run at any speed-up reads back as flown; the
wall stamps give the UTC times of the record. A truncated last record (a killed process) ends the
log; bytes that are not a record are skipped to the next plausible one and counted. A position
of exactly (0, 0) is no fix (what ArduPilot sends before it has one) and is left out.
"""

from __future__ import annotations

import re
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cropduster.geo import GeoOrigin
from cropduster.link.codec import FrameParser, new_mavlink

__all__ = ["DroneLog", "read_drone_log", "tlog_sysid", "WIND_ID"]

GPI_ID, SERVO_ID, WIND_ID = 33, 36, 168
_WANTED = (GPI_ID, SERVO_ID, WIND_ID)
_STAMP = struct.Struct(">Q")
_V1, _V2 = 0xFE, 0xFD
_U32_S = 2**32 / 1e6  # SERVO_OUTPUT_RAW.time_usec wraps after this many seconds
_REBOOT_S = 1.0  # a boot clock running back more than this is a reboot
_MAX_SKEW_US = 86_400 * 10**6  # a stamp this far from the last good one is not a record
_TLOG_RE = re.compile(r"vehicle-(\d+)\.tlog$")


def tlog_sysid(path: Path) -> int | None:
    """The sysid a run directory's ``vehicle-<sysid>.tlog`` names (None for another name)."""
    m = _TLOG_RE.search(Path(path).name)
    return int(m.group(1)) if m else None


@dataclass
class DroneLog:
    """A drone's samples as arrays, in vehicle seconds (``t_s``) with their wall stamps.

    Positions: WGS84 ``lat_deg``/``lon_deg``, ``alt_m`` (MSL), ``rel_alt_m`` (above home),
    ``vel_en_m_s`` (east, north), ``hdg_deg`` (NaN when unknown). Pump: ``pump_t_s``, ``pump_pwm``
    (0 when the output is not reported); ``pump_sampled``: the pump times are reports of the
    level the output has had since the previous report (a tlog), not the times it changed (an
    emulator's own log, ``from_local``). Wind: ``wind`` rows (t_s, speed_m_s, from_deg)."""

    sysid: int
    t_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    wall_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    lat_deg: np.ndarray = field(default_factory=lambda: np.zeros(0))
    lon_deg: np.ndarray = field(default_factory=lambda: np.zeros(0))
    alt_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    rel_alt_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    vel_en_m_s: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    hdg_deg: np.ndarray = field(default_factory=lambda: np.zeros(0))
    pump_t_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    pump_wall_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    pump_pwm: np.ndarray = field(default_factory=lambda: np.zeros(0))
    wind: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    pump_sampled: bool = True
    records: int = 0
    skipped_bytes: int = 0
    truncated: bool = False

    @classmethod
    def from_local(
        cls,
        sysid: int,
        origin: GeoOrigin,
        t_s: np.ndarray,
        east_north_m: np.ndarray,
        pump_pwm: np.ndarray,
        up_m: float = 4.0,
        wall0_s: float = 0.0,
    ) -> DroneLog:
        """A log from samples in the field frame (e.g. an emulator's own record of where each
        vehicle was and what its pump did), so that they go through the same map as a tlog:
        positions and pump PWM at the same times ``t_s`` (each PWM from its time on), velocity
        from the positions."""
        t = np.asarray(t_s, dtype=float)
        en = np.asarray(east_north_m, dtype=float).reshape(-1, 2)
        ll = np.array([origin.to_geodetic(e, n, up_m) for e, n in en], dtype=float).reshape(-1, 3)
        vel = np.asarray(np.gradient(en, t, axis=0)) if len(t) > 1 else np.zeros_like(en)
        return cls(
            sysid,
            t_s=t,
            wall_s=wall0_s + t,
            lat_deg=ll[:, 0],
            lon_deg=ll[:, 1],
            alt_m=ll[:, 2],
            rel_alt_m=np.full(len(t), up_m),
            vel_en_m_s=vel,
            hdg_deg=np.full(len(t), np.nan),
            pump_t_s=t.copy(),
            pump_wall_s=wall0_s + t,
            pump_pwm=np.asarray(pump_pwm, dtype=float),
            pump_sampled=False,
        )


def _frame_len(data: bytes, pos: int, n: int) -> int:
    """Length of the frame starting at ``pos`` (0: not a frame marker; -1: runs past the end)."""
    if pos >= n:
        return -1
    marker = data[pos]
    if marker == _V2:
        if pos + 3 > n:
            return -1
        size = 12 + data[pos + 1] + (13 if data[pos + 2] & 1 else 0)
    elif marker == _V1:
        if pos + 2 > n:
            return -1
        size = 8 + data[pos + 1]
    else:
        return 0
    return size if pos + size <= n else -1


def _header(data: bytes, pos: int) -> tuple[int, int]:
    """(source system, message id) of the frame at ``pos``."""
    if data[pos] == _V2:
        return data[pos + 5], data[pos + 7] | data[pos + 8] << 8 | data[pos + 9] << 16
    return data[pos + 3], data[pos + 5]


class _Clock:
    """The vehicle's boot clock made continuous: a reboot (the clock running back) continues from
    where the last boot left off plus the wall time between, and time_usec's 32-bit wrap is
    undone against the last time_boot_ms."""

    def __init__(self) -> None:
        """A clock that has seen nothing yet."""
        self.offset = 0.0
        self.last_boot: float | None = None
        self.last_t = 0.0
        self.last_wall = 0.0

    def boot(self, boot_s: float, wall_s: float) -> float:
        """Continuous vehicle seconds for a time since boot (s) seen at ``wall_s``."""
        if self.last_boot is not None and boot_s < self.last_boot - _REBOOT_S:
            self.offset = self.last_t + max(0.0, wall_s - self.last_wall) - boot_s
        self.last_boot = boot_s
        self.last_t = boot_s + self.offset
        self.last_wall = wall_s
        return self.last_t

    def usec(self, usec: int, wall_s: float) -> float:
        """Continuous vehicle seconds for a 32-bit time_usec, unwrapped."""
        t = usec / 1e6
        if self.last_boot is not None:
            t += _U32_S * round((self.last_boot - t) / _U32_S)
        return self.boot(t, wall_s)


def read_drone_log(path: str | Path, pump_servo: int = 9, sysid: int | None = None) -> DroneLog:
    """The samples of ``path`` from vehicle ``sysid`` (default: the sysid its name gives)."""
    path = Path(path)
    sysid = tlog_sysid(path) if sysid is None else sysid
    if sysid is None:
        raise ValueError(f"{path}: not a vehicle-<sysid>.tlog and no sysid given")
    data = path.read_bytes()
    parser = FrameParser(new_mavlink(255, 0))
    clock = _Clock()
    log = DroneLog(sysid)
    gpi: list[tuple[float, ...]] = []
    pump: list[tuple[float, float, float]] = []
    wind: list[tuple[float, float, float]] = []
    n, pos, last_us = len(data), 0, None
    while pos + 8 < n:
        stamp = _STAMP.unpack_from(data, pos)[0]
        size = _frame_len(data, pos + 8, n)
        if size == -1:
            log.truncated = True
            break
        if size == 0 or (last_us is not None and abs(stamp - last_us) > _MAX_SKEW_US):
            pos += 1
            log.skipped_bytes += 1
            continue
        start = pos + 8
        pos = start + size
        last_us = stamp
        log.records += 1
        src, mid = _header(data, start)
        if src != sysid or mid not in _WANTED:
            continue
        msgs = parser.feed(data[start:pos])
        if not msgs:
            continue
        m, wall = msgs[0], stamp / 1e6
        if mid == GPI_ID:
            t = clock.boot(m.time_boot_ms / 1e3, wall)
            if m.lat == 0 and m.lon == 0:  # no fix yet (ArduPilot sends zeros before one)
                continue
            gpi.append(
                (
                    t,
                    wall,
                    m.lat / 1e7,
                    m.lon / 1e7,
                    m.alt / 1e3,
                    m.relative_alt / 1e3,
                    m.vy / 100.0,
                    m.vx / 100.0,
                    np.nan if m.hdg == 65535 else m.hdg / 100.0,
                )
            )
        elif mid == SERVO_ID:
            index = pump_servo - 8 * m.port
            if 1 <= index <= 16:
                pwm = getattr(m, f"servo{index}_raw", 0) or 0
                pump.append((clock.usec(m.time_usec, wall), wall, float(pwm)))
        else:
            wind.append((clock.last_t if clock.last_boot is not None else 0.0, m.speed, m.direction))
    if gpi:
        a = np.array(gpi, dtype=float)
        a = a[np.argsort(a[:, 0], kind="stable")]
        log.t_s, log.wall_s, log.lat_deg, log.lon_deg = a[:, 0], a[:, 1], a[:, 2], a[:, 3]
        log.alt_m, log.rel_alt_m, log.vel_en_m_s, log.hdg_deg = a[:, 4], a[:, 5], a[:, 6:8], a[:, 8]
    if pump:
        p = np.array(pump, dtype=float)
        p = p[np.argsort(p[:, 0], kind="stable")]
        log.pump_t_s, log.pump_wall_s, log.pump_pwm = p[:, 0], p[:, 1], p[:, 2]
    if wind:
        log.wind = np.array(wind, dtype=float)
    return log
