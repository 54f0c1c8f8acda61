"""PX4's wind estimate: WIND_COV (231), which PX4 streams unasked while EKF2 estimates the wind
(drag fusion, EKF2_DRAG_CTRL = 1, in flight; without it PX4 publishes none), read from the raw
frames the relay hands Px4Link (MAVSDK's telemetry has no wind) into VehicleState.wind_m_s in
the local frame (x east, y north), as the ArduPilot link reads WIND (docs/autopilot-notes.md
"PX4 wind estimate (WIND_COV)").

An estimate whose horizontal variance is above MAX_VAR_M2_S2 is not kept: PX4 starts its wind
states at 2.0 m^2/s^2 and sends them while they settle (0.13 after a minute in PX4 SITL).
"""

from __future__ import annotations

import math
import struct

from cropduster.link.codec import frame_payload
from cropduster.link.vehicle import VehicleState

__all__ = ["MAX_VAR_M2_S2", "WIND_COV_ID", "WindCovReader", "wind_cov"]

WIND_COV_ID = 231
MAX_VAR_M2_S2 = 1.0  # a 1 m/s standard deviation: above it the estimate has not settled
_PAYLOAD = struct.Struct("<Qffff")  # time_usec, wind_x (north), wind_y (east), wind_z, var_horiz


def wind_cov(frame: bytes) -> tuple[float, float, float] | None:
    """(north m/s, east m/s, horizontal variance m^2/s^2) from a raw WIND_COV frame (MAVLink 1
    or 2), else None (any other message: only its header is read). MAVLink 2 trims zeros."""
    got = frame_payload(frame)
    if got is None or got[0] != WIND_COV_ID:
        return None
    payload = got[1]
    _, north, east, _, var = _PAYLOAD.unpack(payload.ljust(_PAYLOAD.size, b"\0")[: _PAYLOAD.size])
    return north, east, var


class WindCovReader:
    """A frame listener keeping a vehicle's settled WIND_COV estimate in `state.wind_m_s`."""

    def __init__(self, state: VehicleState) -> None:
        self.state = state
        self.unsettled = 0  # estimates refused: variance above MAX_VAR_M2_S2 (or NaN)

    def __call__(self, frame: bytes) -> None:
        """Take one raw frame from the vehicle (any message; only WIND_COV is read)."""
        got = wind_cov(frame)
        if got is None:
            return
        north, east, var = got
        if not (math.isfinite(north) and math.isfinite(east)):
            return
        if not var <= MAX_VAR_M2_S2:  # NaN too
            self.unsettled += 1
            return
        self.state.wind_m_s = (float(east), float(north))
