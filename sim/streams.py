"""The per-client stream scheduler: which messages one client asked for (SET_MESSAGE_INTERVAL,
REQUEST_DATA_STREAM, a flavour's defaults), at what interval, when each is next due, and the
client's paced PARAM_VALUE list. Streams exist only when asked for, as on ArduPilot.
"""

from __future__ import annotations

from collections.abc import Callable

from cropduster_sim.consts import M

MIN_STREAM_INTERVAL_S = 0.02  # streams capped at 50 Hz (simulated)
PARAMS_PER_TICK = 20  # PARAM_VALUEs per client per tick while a list request is served

# Streamable messages (id -> default interval s when a client asks with interval 0)
STREAMABLE = {
    M.MAVLINK_MSG_ID_HEARTBEAT: 1.0,
    M.MAVLINK_MSG_ID_SYS_STATUS: 1.0,
    M.MAVLINK_MSG_ID_GPS_RAW_INT: 1.0,
    M.MAVLINK_MSG_ID_ATTITUDE: 0.25,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 0.25,
    M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: 0.25,
    M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW: 1.0,
    M.MAVLINK_MSG_ID_MISSION_CURRENT: 1.0,
    M.MAVLINK_MSG_ID_VFR_HUD: 1.0,
    M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: 1.0,
    M.MAVLINK_MSG_ID_BATTERY_STATUS: 1.0,
    M.MAVLINK_MSG_ID_AUTOPILOT_VERSION: 10.0,
    M.MAVLINK_MSG_ID_EKF_STATUS_REPORT: 1.0,
    M.MAVLINK_MSG_ID_HOME_POSITION: 5.0,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 1.0,
    M.MAVLINK_MSG_ID_SYSTEM_TIME: 1.0,
    M.MAVLINK_MSG_ID_WIND: 1.0,
}
# REQUEST_DATA_STREAM groups as ArduPilot maps them
DATA_STREAMS = {
    M.MAV_DATA_STREAM_EXTENDED_STATUS: (1, 24, 42, 85, 245),
    M.MAV_DATA_STREAM_RC_CHANNELS: (36,),
    M.MAV_DATA_STREAM_POSITION: (33, 32),
    M.MAV_DATA_STREAM_EXTRA1: (30,),
    M.MAV_DATA_STREAM_EXTRA2: (74,),
    M.MAV_DATA_STREAM_EXTRA3: (147, 193, 2, 168),
}
DATA_STREAMS[M.MAV_DATA_STREAM_ALL] = tuple(i for v in DATA_STREAMS.values() for i in v)

Build = Callable[[int], object | None]  # message id -> message (None: not produced now)
Send = Callable[[object], None]


class StreamScheduler:
    """One client's streams: ``table`` maps message id -> [interval_s, next_due_t]."""

    __slots__ = ("table", "param_cursor")

    def __init__(self) -> None:
        self.table: dict[int, list[float]] = {}
        self.param_cursor: int | None = None  # next PARAM_VALUE index of a list request

    def request(self, mid: int, interval_s: float, t: float) -> None:
        """Send ``mid`` every ``interval_s`` (at most MIN_STREAM_INTERVAL_S), starting at ``t``."""
        self.table[mid] = [max(interval_s, MIN_STREAM_INTERVAL_S), t]

    def default(self, mid: int, interval_s: float, t: float) -> None:
        """A stream the autopilot sends unasked (kept if the client already asked for it)."""
        if mid not in self.table:
            self.request(mid, interval_s, t)

    def request_default(self, mid: int, t: float) -> bool:
        """SET_MESSAGE_INTERVAL with interval 0: the message's default rate. False when the
        message cannot be streamed."""
        if mid not in STREAMABLE:
            return False
        self.request(mid, STREAMABLE[mid], t)
        return True

    def stop(self, mid: int) -> None:
        self.table.pop(mid, None)

    def interval(self, mid: int) -> float | None:
        s = self.table.get(mid)
        return None if s is None else s[0]

    def start_param_list(self) -> None:
        """PARAM_REQUEST_LIST: start (or restart: repeated requests coalesce) the list."""
        self.param_cursor = 0

    def run(
        self,
        t: float,
        build: Build,
        send: Send,
        param_values: Callable[[int, int], list],
        param_count: int,
        on_error: Callable[[int, Exception], None],
    ) -> None:
        """Send every stream that is due at ``t`` (and the next slice of a parameter list). A
        late tick may send a stream twice so its rate holds on the simulated clock; a longer
        stall is skipped, never burst out. A message that cannot be built or sent goes to
        ``on_error`` and is skipped, so it never starves the client's other streams."""
        if self.param_cursor is not None:
            i = self.param_cursor
            for msg in param_values(i, i + PARAMS_PER_TICK):
                send(msg)
            i += PARAMS_PER_TICK
            self.param_cursor = i if i < param_count else None
        for mid, s in self.table.items():
            if t >= s[1]:
                try:
                    msg = build(mid)
                    if msg is not None:
                        send(msg)
                except Exception as exc:
                    on_error(mid, exc)
                    msg = None
                s[1] += s[0]
                if t >= s[1] and msg is not None and s[1] > t - s[0]:
                    send(msg)  # one interval behind: catch up once
                    s[1] += s[0]
                if s[1] <= t:
                    s[1] = t + s[0]
