"""Helpers for the pump-guard flight tests: an independent observer of a vehicle's own
SERVO_OUTPUT_RAW and GLOBAL_POSITION_INT (a second connection, never the planner's), and a TCP
relay between the planner and a vehicle whose two directions can be cut at once."""

from __future__ import annotations

import socket
import threading
import time

from cropduster.link.codec import connect
from cropduster.link.codec import mavlink as M

OBSERVER_SYSID = 250  # not MAV_GCS_SYSID: its traffic never satisfies the guard


class Observer:
    """A pymavlink connection (system 250, no heartbeats) recording, on the vehicle's own
    clock, output ``servo``'s PWM and the position, from a background thread."""

    def __init__(self, port: int, servo: int = 9, hz: float = 50.0, sysid: int = 1) -> None:
        self.conn = connect(
            f"tcp:127.0.0.1:{port}", source_system=OBSERVER_SYSID, source_component=191, autoreconnect=False
        )
        self.servo = servo
        self.sysid = sysid
        self.foreign = 0  # messages from other systems (none expected)
        self.pwm: list[tuple[float, int]] = []  # (vehicle boot s, PWM)
        self.pos: list[tuple[float, int, int, float]] = []  # (boot s, lat e7, lon e7, vx m/s east)
        self.acks: list[tuple[float, int, int]] = []  # (wall s, command, result)
        self.texts: list[str] = []
        self.cdg_ok: list[tuple[float, int]] = []  # (boot s, the guard's CDG_OK bits)
        self.lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="observer", daemon=True)
        self._thread.start()
        for mid in (M.MAVLINK_MSG_ID_SERVO_OUTPUT_RAW, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT):
            self.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, mid, 1e6 / hz)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                m = self.conn.recv_match(blocking=True, timeout=0.1)
            except OSError:
                return
            if m is None:
                continue
            kind = m.get_type()
            if m.get_srcSystem() != self.sysid:
                self.foreign += 1
                continue
            with self.lock:
                if kind == "SERVO_OUTPUT_RAW" and m.port == 0:
                    self.pwm.append((m.time_usec / 1e6, getattr(m, f"servo{self.servo}_raw")))
                elif kind == "GLOBAL_POSITION_INT":
                    self.pos.append((m.time_boot_ms / 1e3, m.lat, m.lon, m.vy / 100.0))
                elif kind == "COMMAND_ACK":
                    self.acks.append((time.monotonic(), m.command, m.result))
                elif kind == "STATUSTEXT":
                    self.texts.append(m.text)
                elif kind == "NAMED_VALUE_FLOAT" and m.name == "CDG_OK":
                    self.cdg_ok.append((m.time_boot_ms / 1e3, int(m.value)))

    def command(self, cmd: int, *p: float) -> None:
        """COMMAND_LONG to the vehicle (not waited for)."""
        self.conn.mav.command_long_send(self.sysid, 1, cmd, 0, *(list(p) + [0.0] * (7 - len(p))))

    def wait_released(self, after_s: float, timeout_s: float) -> bool:
        """Wait (wall) for a CDG_OK report of 0 (nothing held) made after boot time ``after_s``."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            with self.lock:
                if any(t > after_s and bits == 0 for t, bits in self.cdg_ok):
                    return True
            time.sleep(0.01)
        return False

    def latest(self) -> int | None:
        """The last PWM seen."""
        with self.lock:
            return self.pwm[-1][1] if self.pwm else None

    def first_at(self, pwm: int, after_s: float) -> float | None:
        """Vehicle boot time of the first report of ``pwm`` at or after ``after_s``."""
        with self.lock:
            return next((t for t, p in self.pwm if t >= after_s and p == pwm), None)

    def wait_pwm(self, pwm: int, timeout_s: float) -> bool:
        """Wait (wall) until the last PWM seen is ``pwm``."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if self.latest() == pwm:
                return True
            time.sleep(0.01)
        return False

    def close(self) -> None:
        """Stop the reader, close the connection."""
        self._stop.set()
        self._thread.join(5)
        self.conn.close()


class CutRelay:
    """A TCP relay 127.0.0.1:``port`` -> the vehicle at ``target``: `cut()` drops everything in
    both directions from then on (the sockets stay open: a radio out of range, not a close)."""

    def __init__(self, target: int) -> None:
        self.target = target
        self.server = socket.socket()
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self.server.bind(("127.0.0.1", 0))
        self.server.listen(4)
        self.port = self.server.getsockname()[1]
        self.is_cut = threading.Event()
        self.socks: list[socket.socket] = []
        threading.Thread(target=self._accept, daemon=True).start()

    def _accept(self) -> None:
        while True:
            try:
                a, _ = self.server.accept()
            except OSError:
                return
            b = None
            for _ in range(300):  # a rebooting SITL reopens its port after a while
                try:
                    b = socket.create_connection(("127.0.0.1", self.target))
                    break
                except OSError:
                    time.sleep(0.1)
            if b is None:
                a.close()
                continue
            self.socks += [a, b]
            threading.Thread(target=self._pipe, args=(a, b), daemon=True).start()
            threading.Thread(target=self._pipe, args=(b, a), daemon=True).start()

    def _pipe(self, src: socket.socket, dst: socket.socket) -> None:
        while True:
            try:
                data = src.recv(65536)
            except OSError:
                return
            if not data:  # one side closed: close the other, as a direct connection would
                for sock in (src, dst):
                    try:
                        sock.shutdown(socket.SHUT_RDWR)
                    except OSError:
                        pass
                return
            if not self.is_cut.is_set():
                try:
                    dst.sendall(data)
                except OSError:
                    return

    def cut(self) -> None:
        """From now on nothing passes, either way."""
        self.is_cut.set()

    def close(self) -> None:
        """Close the listening socket and every relayed connection."""
        self.server.close()
        for s in self.socks:
            try:
                s.close()
            except OSError:
                pass
