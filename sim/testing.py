"""A small blocking pymavlink ground station for tests and examples (not used by the emulator)."""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager

from cropduster.link.codec import connect
from cropduster.link.codec import mavlink as M
from cropduster_sim.channel import Channel
from cropduster_sim.emulator import EmulatorConfig, EmulatorThread
from cropduster_sim.vehicle import Vehicle, VehicleConfig


class Gcs:
    """A pymavlink TCP client with helpers that wait on wall time (scaled by the caller)."""

    def __init__(
        self, port: int, host: str = "127.0.0.1", source_system: int = 255, timeout: float = 10.0
    ) -> None:
        self.conn = connect(
            f"tcp:{host}:{port}", source_system=source_system, source_component=190, autoreconnect=False
        )
        self.timeout = timeout
        self.mav = self.conn.mav
        self.seen: dict[str, object] = {}
        self.auto_heartbeat: float | None = None  # wall seconds between GCS heartbeats, if set
        self._last_hb = 0.0
        self.texts: list[str] = []

    def close(self) -> None:
        self.conn.close()

    def heartbeat(self) -> None:
        self.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)

    def recv(self, types: str | list[str] | None = None, timeout: float | None = None, cond=None):
        """Next message of the given type(s) (optionally satisfying cond), or None on timeout."""
        if isinstance(types, str):
            types = [types]
        end = time.monotonic() + (self.timeout if timeout is None else timeout)
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return None
            if self.auto_heartbeat is not None:
                now = time.monotonic()
                if now - self._last_hb >= self.auto_heartbeat:
                    self._last_hb = now
                    self.heartbeat()
                left = min(left, self.auto_heartbeat)
            m = self.conn.recv_match(blocking=True, timeout=min(left, 0.2))
            if m is None:
                continue
            t = m.get_type()
            self.seen[t] = m
            if t == "STATUSTEXT":
                self.texts.append(m.text)
            if types is not None and t not in types:
                continue
            if cond is not None and not cond(m):
                continue
            return m

    def wait_heartbeat(self, timeout: float | None = None):
        hb = self.recv("HEARTBEAT", timeout)
        if hb is not None:
            self.conn.target_system = hb.get_srcSystem()
            self.conn.target_component = 0  # what pymavlink users send (broadcast component)
        return hb

    def command(
        self, cmd: int, *params: float, timeout: float | None = None, target_system: int | None = None
    ) -> int | None:
        """COMMAND_LONG and wait for its COMMAND_ACK; returns the result (None on timeout)."""
        p = list(params) + [0.0] * (7 - len(params))
        ts = self.conn.target_system if target_system is None else target_system
        self.mav.command_long_send(ts, self.conn.target_component, cmd, 0, *p)
        ack = self.recv("COMMAND_ACK", timeout, cond=lambda m: m.command == cmd)
        return None if ack is None else ack.result

    def set_mode(self, mode: int, timeout: float | None = None) -> int | None:
        return self.command(M.MAV_CMD_DO_SET_MODE, M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode, timeout=timeout)

    def request(self, msg_id: int, hz: float) -> int | None:
        return self.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / hz)

    def goto_local(self, north: float, east: float, down: float) -> None:
        self.mav.set_position_target_local_ned_send(
            0,
            self.conn.target_system,
            0,
            M.MAV_FRAME_LOCAL_NED,
            3576,
            north,
            east,
            down,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
            0,
        )

    def wait_text(self, fragment: str, timeout: float | None = None) -> str | None:
        """A STATUSTEXT containing ``fragment`` (already received or arriving within timeout)."""
        for t in self.texts:
            if fragment in t:
                return t
        m = self.recv("STATUSTEXT", timeout, cond=lambda m: fragment in m.text)
        return None if m is None else m.text

    def wait(self, types, cond, timeout: float | None = None):
        return self.recv(types, timeout, cond)


class Repeater:
    """Sends ``send(mav)`` every ``period`` wall seconds from a background thread, on a TCP
    connection of its own (same source system), so a busy test thread cannot starve a stream
    that must keep flowing (GCS heartbeats, offboard setpoints). Context manager."""

    def __init__(
        self, port: int, send, period: float = 0.02, source_system: int = 255, host: str = "127.0.0.1"
    ) -> None:
        import threading

        self.conn = connect(
            f"tcp:{host}:{port}", source_system=source_system, source_component=190, autoreconnect=False
        )
        self.send = send
        self.period = period
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="gcs-repeater", daemon=True)

    def _run(self) -> None:
        while not self._stop.is_set():
            self.send(self.conn.mav)
            self._stop.wait(self.period)

    def start(self):
        self._thread.start()
        return self

    def stop(self) -> None:
        """Stop sending (the connection stays open: silence, not a disconnect)."""
        self._stop.set()
        self._thread.join(5)

    def close(self) -> None:
        self.stop()
        self.conn.close()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()


class HeartbeatThread(Repeater):
    """GCS heartbeats every ``period`` wall seconds from a background thread (see Repeater)."""

    def __init__(
        self, port: int, period: float = 0.02, source_system: int = 255, host: str = "127.0.0.1"
    ) -> None:
        super().__init__(
            port,
            lambda mav: mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0),
            period,
            source_system,
            host,
        )


def spray_drone() -> tuple[tuple[str, float], ...]:
    """The bundled missions' autopilot configuration (sim/params/spray-drone.parm)."""
    from cropduster_sim.params import SPRAY_DRONE_PARM, read_parm

    return tuple(read_parm(SPRAY_DRONE_PARM))


@contextmanager
def emulator_and_gcs(
    speedup: float, boot_s: float = 41.0, params: tuple = ()
) -> Iterator[tuple[object, Gcs]]:
    """One emulated vehicle on an ephemeral port and a blocking GCS that has seen its heartbeat
    (``boot_s``: SITL's ~41 s unless a test shortens it; ``params``: a .parm's values)."""
    th = EmulatorThread(
        EmulatorConfig(vehicles=1, base_port=0, speedup=speedup, boot_s=boot_s, params=params)
    )
    th.start()
    g = Gcs(th.addresses[0][1])
    try:
        if g.wait_heartbeat() is None:
            raise RuntimeError("no HEARTBEAT from the emulator")
        yield th, g
    finally:
        g.close()
        th.stop()


def event_where(v, prefix: str) -> tuple[float, tuple[float, float, float]]:
    """(t, (n, e, alt)) recorded by the vehicle for its first event starting with ``prefix``
    (events like 'gcs failsafe at n,e,alt'): assert on the state at the event, not a later read."""
    for t, e in list(v.events):
        if e.startswith(prefix) and " at " in e:
            n, east, alt = (float(c) for c in e.rsplit(" at ", 1)[1].split(","))
            return t, (n, east, alt)
    raise AssertionError(f"no event {prefix!r} in {v.events[-10:]}")


def item(
    seq: int,
    command: int,
    lat: float = 0.0,
    lon: float = 0.0,
    alt: float = 0.0,
    p1: float = 0.0,
    p2: float = 0.0,
    p3: float = 0.0,
    p4: float = 0.0,
    frame: int = M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
    mission_type: int = 0,
):
    """A MISSION_ITEM_INT (lat/lon in degrees) for upload."""
    return M.MAVLink_mission_item_int_message(
        0,
        0,
        seq,
        frame,
        command,
        0,
        1,
        p1,
        p2,
        p3,
        p4,
        int(round(lat * 1e7)),
        int(round(lon * 1e7)),
        alt,
        mission_type,
    )


def upload(g: Gcs, items: list, mission_type: int = 0, timeout: float = 5.0) -> int | None:
    """The MISSION_COUNT / MISSION_REQUEST_INT / MISSION_ITEM_INT upload; returns the ACK type."""
    ts = g.conn.target_system
    g.mav.mission_count_send(ts, 0, len(items), mission_type)
    while True:
        m = g.recv(["MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"], timeout)
        if m is None:
            return None
        if m.get_type() == "MISSION_ACK":
            return m.type
        it = items[m.seq]
        it.target_system, it.target_component, it.mission_type = ts, 0, mission_type
        g.mav.send(it)


def download(g: Gcs, mission_type: int = 0, timeout: float = 5.0) -> list | None:
    """MISSION_REQUEST_LIST then each MISSION_REQUEST_INT; returns the items (None on timeout)."""
    ts = g.conn.target_system
    g.mav.mission_request_list_send(ts, 0, mission_type)
    c = g.recv("MISSION_COUNT", timeout)
    if c is None:
        return None
    out = []
    for seq in range(c.count):
        g.mav.mission_request_int_send(ts, 0, seq, mission_type)
        m = g.recv("MISSION_ITEM_INT", timeout, cond=lambda m, s=seq: m.seq == s)
        if m is None:
            return None
        out.append(m)
    g.mav.mission_ack_send(ts, 0, M.MAV_MISSION_ACCEPTED, mission_type)
    return out


EKF_OK = 0x33F  # EKF_STATUS_REPORT flags of a usable position estimate (none of 0x480 set)


def ekf_ready(m) -> bool:
    """An EKF_STATUS_REPORT that shows a usable position (what a robust client waits for)."""
    return (m.flags & EKF_OK) == EKF_OK and not m.flags & 0x480


def ready_gcs(g: Gcs) -> None:
    """Request the planner's streams at 5 Hz and wait for the position estimate (test helper:
    failures raise AssertionError)."""
    for mid in (
        M.MAVLINK_MSG_ID_LOCAL_POSITION_NED,
        M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
        M.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
        M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW,
        M.MAVLINK_MSG_ID_SYS_STATUS,
    ):
        assert g.request(mid, 5) == M.MAV_RESULT_ACCEPTED
    assert g.wait("EKF_STATUS_REPORT", ekf_ready) is not None


def take_off(g: Gcs, alt: float = 10.0) -> None:
    """The robust ArduCopter sequence: streams, EKF flags, GUIDED, arm, NAV_TAKEOFF, climb."""
    ready_gcs(g)
    assert g.set_mode(4) == M.MAV_RESULT_ACCEPTED
    assert g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
    assert g.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt) == M.MAV_RESULT_ACCEPTED
    assert g.wait("LOCAL_POSITION_NED", lambda m: m.z < -(alt - 0.3)) is not None


def wait_for(pred, timeout: float, what: str) -> None:
    """Poll ``pred`` until true; AssertionError naming ``what`` after ``timeout`` wall s."""
    end = time.monotonic() + timeout
    while not pred():
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)


class RecordingChannel(Channel):
    """A vehicle Channel that keeps every message sent to it (direct, socket-free tests)."""

    def __init__(self) -> None:
        super().__init__()
        self.out: list = []

    def send(self, msg: object) -> None:
        if msg is not None:
            self.out.append(msg)

    def of(self, kind: str) -> list:
        return [m for m in self.out if m.get_type() == kind]


class Direct:
    """Drive one Vehicle without sockets or wall time: messages go through a real MAVLink
    pack/parse round trip, time advances in 0.05 s physics steps."""

    def __init__(self, cls=None, boot_s: float = 1.0, source_system: int = 255, params: tuple = ()) -> None:
        from cropduster.link.codec import new_mavlink
        from cropduster_sim.emulator import DEFAULT_HOME

        cls = Vehicle if cls is None else cls
        self.v = cls(VehicleConfig(1, DEFAULT_HOME, boot_s=boot_s, params=params))
        self.ch = RecordingChannel()
        self.v.attach(self.ch)
        self.gcs = new_mavlink(source_system, 190)

    def deliver(self, msg) -> None:
        m = self.gcs.parse_buffer(bytes(msg.pack(self.gcs)))[0]
        self.v.handle(m, self.ch)

    def command(self, cmd: int, *p: float) -> int:
        params = list(p) + [0.0] * (7 - len(p))
        n = len(self.ch.out)
        self.deliver(M.MAVLink_command_long_message(1, 1, cmd, 0, *params))
        acks = [m for m in self.ch.out[n:] if m.get_type() == "COMMAND_ACK" and m.command == cmd]
        assert acks, f"no COMMAND_ACK for {cmd}"
        return acks[-1].result

    def run(self, secs: float) -> None:
        end = self.v.t + secs
        while self.v.t < end - 1e-9:
            self.v.update(min(self.v.t + 0.05, end))

    def heartbeat(self) -> None:
        self.deliver(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))

    def local(
        self,
        n: float,
        e: float,
        d: float,
        mask: int = 3576,
        vn: float = 0.0,
        ve: float = 0.0,
        vd: float = 0.0,
        frame: int = M.MAV_FRAME_LOCAL_NED,
    ) -> None:
        self.deliver(
            M.MAVLink_set_position_target_local_ned_message(
                0, 1, 1, frame, mask, n, e, d, vn, ve, vd, 0, 0, 0, 0, 0
            )
        )

    def fly(self, alt: float = 10.0) -> None:
        """Boot, GUIDED, arm, take off to ``alt`` and climb there."""
        self.run(max(0.0, self.v.cfg.boot_s + 0.1 - self.v.t))
        assert self.command(M.MAV_CMD_DO_SET_MODE, 1, 4) == M.MAV_RESULT_ACCEPTED
        assert self.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == M.MAV_RESULT_ACCEPTED
        assert self.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt) == M.MAV_RESULT_ACCEPTED
        end = self.v.t + 60.0
        while abs(self.v.alt - alt) > 0.1 or abs(self.v.vd) > 0.05:  # spool-up, climb, settle
            assert self.v.t < end, (self.v.alt, self.v.events[-3:])
            self.run(0.5)
