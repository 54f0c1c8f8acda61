"""A vehicle's .tlog read into time series, and its stamps put on the mission clock.

A tlog (cropduster.link.tlog) stamps each frame with the wall clock; decisions.jsonl is keyed on
the mission clock (wall seconds since every drone answered x speedup). The two are tied by the
planner's own setpoints: each tick's setpoint goes out in SET_POSITION_TARGET_GLOBAL_INT frames
that the tlog records, so the earliest send of a tick's setpoint, over all ticks, gives the wall
time of mission time 0 (to within one streaming period at best; any lag only makes sends later).
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cropduster.geo import GeoOrigin, from_degE7
from cropduster.link.ardupilot_telemetry import MODE_NAMES
from cropduster.link.codec import FrameParser, new_mavlink

__all__ = ["VehicleTrack", "read_tlog", "tlog_frames", "wall_at_mission_zero", "GCS_TYPE"]

_STAMP = struct.Struct(">Q")
GCS_TYPE = 6  # MAV_TYPE_GCS
_NO_AUTOPILOT = 8  # MAV_AUTOPILOT_INVALID: a GCS's heartbeat
_ARMED = 128  # MAV_MODE_FLAG_SAFETY_ARMED


def tlog_frames(data: bytes) -> list[tuple[float, bytes]]:
    """The (wall seconds, frame bytes) records of a tlog's bytes; a truncated last record (a
    killed writer) is dropped."""
    out: list[tuple[float, bytes]] = []
    i, n = 0, len(data)
    while i + 8 + 3 <= n:
        (us,) = _STAMP.unpack_from(data, i)
        j = i + 8
        marker, length = data[j], data[j + 1]
        if marker == 0xFD:
            size = 12 + length + (13 if data[j + 2] & 1 else 0)
        elif marker == 0xFE:
            size = 8 + length
        else:  # not a record boundary: the file is not a tlog past here
            break
        if j + size > n:
            break
        out.append((us / 1e6, data[j : j + size]))
        i = j + size
    return out


@dataclass
class VehicleTrack:
    """One vehicle's telemetry as arrays of wall-clock stamps (seconds) and values; ``to_mission``
    puts every stamp on the mission clock."""

    sysid: int
    pos_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    xy: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    heading_deg: np.ndarray = field(default_factory=lambda: np.zeros(0))
    hb_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    modes: list[str] = field(default_factory=list)
    armed: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    servo_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    pump_fraction: np.ndarray = field(default_factory=lambda: np.zeros(0))
    battery_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    battery_pct: np.ndarray = field(default_factory=lambda: np.zeros(0))
    heard_t: np.ndarray = field(default_factory=lambda: np.zeros(0))  # every frame it sent
    setpoint_t: np.ndarray = field(default_factory=lambda: np.zeros(0))  # our setpoints to it
    setpoint_xy: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))

    def to_mission(self, wall_t0: float, speedup: float) -> None:
        """Every stamp from wall seconds to mission seconds: (wall - wall_t0) x speedup."""
        for name in ("pos_t", "hb_t", "servo_t", "battery_t", "heard_t", "setpoint_t"):
            setattr(self, name, (getattr(self, name) - wall_t0) * speedup)


def _mode_name(autopilot: int, custom_mode: int) -> str:
    if autopilot == 3:  # MAV_AUTOPILOT_ARDUPILOTMEGA
        return MODE_NAMES.get(custom_mode, str(custom_mode))
    return f"mode {custom_mode}"


def read_tlog(path: str | Path, origin: GeoOrigin, pump_servo: int) -> VehicleTrack:
    """The vehicle's positions (GLOBAL_POSITION_INT, local metres), heading, mode and armed
    (HEARTBEAT), pump fraction (SERVO_OUTPUT_RAW on ``pump_servo`` within its SERVOn_MIN..MAX,
    1000..2000 µs unless the tlog's PARAM_VALUEs say otherwise), battery (SYS_STATUS) and our
    setpoints to it (SET_POSITION_TARGET_GLOBAL_INT), stamped in wall seconds."""
    parser = FrameParser(new_mavlink(0, 0))
    rows: dict[str, list[Any]] = {k: [] for k in ("pos", "hb", "servo", "bat", "heard", "sp")}
    lo, hi = 1000.0, 2000.0
    sysid: int | None = None
    for t, frame in tlog_frames(Path(path).read_bytes()):
        for m in parser.feed(frame):
            kind, src = m.get_type(), m.get_srcSystem()
            if kind == "SET_POSITION_TARGET_GLOBAL_INT":
                x, y, _ = origin.to_enu(from_degE7(m.lat_int), from_degE7(m.lon_int), origin.alt_m)
                rows["sp"].append((t, x, y))
                continue
            if kind == "HEARTBEAT" and (m.type == GCS_TYPE or m.autopilot == _NO_AUTOPILOT):
                continue
            if src == 255 or (sysid is not None and src != sysid):
                continue  # a GCS's frame, or another system's
            if kind == "HEARTBEAT":
                sysid = src
                rows["hb"].append((t, _mode_name(m.autopilot, m.custom_mode), bool(m.base_mode & _ARMED)))
            rows["heard"].append(t)
            if kind == "GLOBAL_POSITION_INT" and (m.lat or m.lon):
                x, y, _ = origin.to_enu(from_degE7(m.lat), from_degE7(m.lon), origin.alt_m)
                hdg = m.hdg / 100.0 if m.hdg != 65535 else math.degrees(math.atan2(m.vy, m.vx)) % 360
                rows["pos"].append((t, x, y, hdg))
            elif kind == "SERVO_OUTPUT_RAW" and m.port == 0:
                pwm = getattr(m, f"servo{pump_servo}_raw", 0) or 0
                frac = 0.0 if pwm <= 0 else min(max((pwm - lo) / (hi - lo), 0.0), 1.0)
                rows["servo"].append((t, frac))
            elif kind == "SYS_STATUS" and m.battery_remaining >= 0:
                rows["bat"].append((t, float(m.battery_remaining)))
            elif kind == "PARAM_VALUE":
                name = m.param_id if isinstance(m.param_id, str) else m.param_id.decode()
                if name == f"SERVO{pump_servo}_MIN":
                    lo = float(m.param_value)
                elif name == f"SERVO{pump_servo}_MAX":
                    hi = float(m.param_value)
    tr = VehicleTrack(sysid if sysid is not None else 0)
    if rows["pos"]:
        a = np.array(rows["pos"], dtype=float)
        tr.pos_t, tr.xy, tr.heading_deg = a[:, 0], a[:, 1:3], a[:, 3]
    if rows["hb"]:
        tr.hb_t = np.array([r[0] for r in rows["hb"]])
        tr.modes = [r[1] for r in rows["hb"]]
        tr.armed = np.array([r[2] for r in rows["hb"]], dtype=bool)
    if rows["servo"]:
        a = np.array(rows["servo"], dtype=float)
        tr.servo_t, tr.pump_fraction = a[:, 0], a[:, 1]
    if rows["bat"]:
        a = np.array(rows["bat"], dtype=float)
        tr.battery_t, tr.battery_pct = a[:, 0], a[:, 1]
    tr.heard_t = np.array(rows["heard"], dtype=float)
    if rows["sp"]:
        a = np.array(rows["sp"], dtype=float)
        tr.setpoint_t, tr.setpoint_xy = a[:, 0], a[:, 1:3]
    return tr


def wall_at_mission_zero(
    track: VehicleTrack, tick_t: np.ndarray, setpoints: np.ndarray, speedup: float, tol_m: float = 0.05
) -> float | None:
    """The wall time of mission time 0 from one vehicle: for each tick whose setpoint differs
    from the previous tick's (so a send can be told apart), the first send of that setpoint after
    it appears; the earliest (wall - tick time / speedup) over the ticks, ignoring
    matches more than 0.5 wall s before the median (a path crossing itself). None when no setpoint
    sent matches one decided (a tlog without our setpoints)."""
    from scipy.spatial import cKDTree

    sp = np.asarray(setpoints, dtype=float).reshape(-1, 2)
    if not len(track.setpoint_t) or len(sp) < 2:
        return None
    moved = np.r_[False, np.hypot(*np.diff(sp, axis=0).T) > 4 * tol_m]
    if not moved.any():
        return None
    ticks, pts = np.asarray(tick_t, dtype=float)[moved], sp[moved]
    dist, k = cKDTree(pts).query(track.setpoint_xy, distance_upper_bound=tol_m)
    ok = np.isfinite(dist)
    if not ok.any():
        return None
    offsets = track.setpoint_t[ok] - ticks[k[ok]] / float(speedup)
    # a later tick's setpoint may pass within tol_m of an earlier one (crossing paths): such a
    # match lies far from the others, which crowd just above the true value
    typical = float(np.median(offsets))
    return float(np.min(offsets[offsets >= typical - 0.5]))
