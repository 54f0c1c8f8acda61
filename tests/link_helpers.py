"""Helpers for the link tests: an emulator on ephemeral ports, readers of its logs, and byte
bridges that put a UDP or serial (pty) hop between a link and the emulator's TCP port."""

from __future__ import annotations

import asyncio
import contextlib
import os
import pty
import tty
from pathlib import Path

from cropduster.link.codec import connect
from cropduster_sim.emulator import EmulatorConfig, EmulatorThread

SPEEDUP = 10.0
BOOT_S = 3.0  # a short EKF boot, explicitly (the real figure is ~41 s)


def start_emulator(tmp_path: Path, **kw) -> EmulatorThread:
    """An emulator thread on free ports (speedup and boot of the link tests unless told)."""
    kw.setdefault("speedup", SPEEDUP)
    kw.setdefault("boot_s", BOOT_S)
    if kw["boot_s"] is None:  # None: the emulator's own default (SITL's figure)
        del kw["boot_s"]
    th = EmulatorThread(
        EmulatorConfig(vehicles=kw.pop("vehicles", 1), base_port=0, log_dir=tmp_path / "emu", **kw)
    )
    th.start()
    return th


def read_tlog(path: Path, types: tuple[str, ...] | None = None) -> list:
    """Every message of a .tlog, read back by pymavlink (``msg._timestamp`` in seconds); with
    ``types``, only the messages of those types (the same messages, in order)."""
    if types is not None:
        got = _read_tlog_of_types(Path(path), frozenset(types))
        if got is not None:
            return got
    conn = connect(str(path))
    out = []
    while True:
        m = conn.recv_match()
        if m is None:
            return out
        if m.get_type() != "BAD_DATA" and (types is None or m.get_type() in types):
            out.append(m)


def _read_tlog_of_types(path: Path, types: frozenset[str]) -> list | None:
    """read_tlog's messages of ``types`` by walking the .tlog's records (8-byte big-endian
    microseconds, then one MAVLink frame) and decoding, with pymavlink and its CRC check, only the
    frames of those message ids: a flight's tlog holds tens of thousands of frames and decoding
    them all is most of the time a test spends reading it. None when a record is not a frame
    (the caller then reads the whole file through pymavlink's own parser)."""
    from cropduster.link.codec import mavlink as M

    ids = {mid for mid, cls in M.mavlink_map.items() if cls.msgname in types}
    data = path.read_bytes()
    mav = M.MAVLink(None)
    out, k, n = [], 0, len(data)
    while k + 8 < n:
        magic = data[k + 8]
        if magic == M.PROTOCOL_MARKER_V2:
            if k + 18 > n:
                break
            size = 12 + data[k + 9] + (M.MAVLINK_SIGNATURE_BLOCK_LEN if data[k + 10] & 1 else 0)
            mid = int.from_bytes(data[k + 15 : k + 18], "little")
        elif magic == M.PROTOCOL_MARKER_V1:
            if k + 14 > n:
                break
            size, mid = 8 + data[k + 9], data[k + 13]
        else:
            return None
        if k + 8 + size > n:
            break  # a torn last record (a killed writer): pymavlink's parser drops it too
        if mid in ids:
            try:
                m = mav.decode(bytearray(data[k + 8 : k + 8 + size]))
            except M.MAVError:
                m = None  # pymavlink's parser makes it BAD_DATA, which read_tlog leaves out
            if m is not None:
                m._timestamp = int.from_bytes(data[k : k + 8], "big") * 1e-6
                out.append(m)
        k += 8 + size
    return out


def emulator_tlog(tmp_path: Path, sysid: int = 1) -> list:
    """The emulator's own record of its first client (both directions, simulated time)."""
    logs = sorted((tmp_path / "emu").glob(f"v{sysid}-c*.tlog"))
    assert logs, f"no emulator tlog in {tmp_path / 'emu'}"
    return read_tlog(logs[0])


class Bridge:
    """Forwards bytes between the emulator's TCP port and another hop; ``paused`` drops them
    (a link cut), both ways."""

    def __init__(self, tcp_port: int) -> None:
        self.tcp_port = tcp_port
        self.paused = False
        self._writer: asyncio.StreamWriter | None = None
        self._tasks: list[asyncio.Task] = []

    async def _open_tcp(self) -> None:
        """Connect to the emulator's TCP port and start pumping its bytes to the hop."""
        reader, self._writer = await asyncio.open_connection("127.0.0.1", self.tcp_port)
        self._tasks.append(asyncio.get_running_loop().create_task(self._pump(reader)))

    async def _pump(self, reader: asyncio.StreamReader) -> None:
        """The emulator's bytes to the hop (dropped while paused)."""
        while data := await reader.read(65536):
            if not self.paused:
                self.to_hop(data)

    def to_tcp(self, data: bytes) -> None:
        """Bytes from the hop to the emulator (dropped while paused)."""
        if not self.paused and self._writer is not None:
            self._writer.write(data)

    def to_hop(self, data: bytes) -> None:
        """Bytes from the emulator to the hop."""
        raise NotImplementedError

    async def close(self) -> None:
        """Stop the bridge (its tasks awaited); a pump that died of an error raises it here."""
        died = [t for t in self._tasks if t.done() and not t.cancelled() and t.exception()]
        for t in self._tasks:
            t.cancel()
        if self._tasks:
            await asyncio.wait(self._tasks)
        if self._writer is not None:
            self._writer.close()
        if died:
            raise RuntimeError("the bridge's pump died") from died[0].exception()


class UdpBridge(Bridge, asyncio.DatagramProtocol):
    """``listen=True``: the bridge binds (the link uses ``udpout:``); else it sends to the
    link's ``udpin:`` port."""

    def __init__(self, tcp_port: int, link_port: int | None = None) -> None:
        super().__init__(tcp_port)
        self.peer = ("127.0.0.1", link_port) if link_port is not None else None
        self._dg = None

    async def start(self) -> int:
        """Open both sides, the datagram one first (the emulator's first bytes can arrive while
        the TCP side is still being set up); what the link connects to."""
        loop = asyncio.get_running_loop()
        self._dg, _ = await loop.create_datagram_endpoint(lambda: self, local_addr=("127.0.0.1", 0))
        await self._open_tcp()
        return self._dg.get_extra_info("sockname")[1]

    def datagram_received(self, data: bytes, addr) -> None:
        """A datagram from the link: its sender becomes the peer."""
        self.peer = addr
        self.to_tcp(data)

    def to_hop(self, data: bytes) -> None:
        """Bytes from the emulator to the hop."""
        if self.peer is not None:
            self._dg.sendto(data, self.peer)

    async def close(self) -> None:
        """Stop the bridge (its tasks awaited)."""
        await super().close()
        if self._dg is not None:
            self._dg.close()


class PtyBridge(Bridge):
    """A pseudo-terminal: the link opens ``device`` as a serial port."""

    async def start(self) -> str:
        """Open both sides; what the link connects to."""
        self.master, slave = pty.openpty()
        tty.setraw(slave)
        self.device = os.ttyname(slave)
        self._slave = slave
        os.set_blocking(self.master, False)
        await self._open_tcp()
        asyncio.get_running_loop().add_reader(self.master, self._readable)
        return self.device

    def _readable(self) -> None:
        """Bytes the link wrote to the pseudo-terminal."""
        with contextlib.suppress(OSError):
            self.to_tcp(os.read(self.master, 65536))

    def to_hop(self, data: bytes) -> None:
        """Bytes from the emulator to the hop."""
        with contextlib.suppress(BlockingIOError):
            os.write(self.master, data)

    async def close(self) -> None:
        """Stop the bridge (its tasks awaited)."""
        await super().close()
        asyncio.get_running_loop().remove_reader(self.master)
        os.close(self.master)
        os.close(self._slave)
