"""A MAVLink FTP client that uploads a file and proves it arrived intact (ArduPilot's
CalcFileCRC32), written on the protocol (cropduster.onboard.ftp_codec).

pymavlink 2.4.50 has ``pymavlink.mavftp``, but it does not serve here: it blocks on a mavutil
connection of its own (``recv_match``), where our links are asyncio transports, and its
CalcFileCRC32 only logs the CRC instead of returning it, so a caller cannot check an upload.

Upload (`FtpClient.upload`): if the remote file's CRC already equals the data's, nothing is
sent (unchanged); otherwise the data goes to ``<path>.part`` (CreateFile, WriteFile in 239-byte
chunks, TerminateSession), that file's CRC is checked, and only then is it renamed over
``path``. A vehicle whose folder for ``path`` does not exist yet (ArduPilot NAKs CreateFile
there with FileNotFound: a fresh SITL or SD card that never ran a script) gets the folder made
by CreateDirectory (docs/autopilot-notes.md#lua-scripting), and the write is tried once more.
A wrong CRC (a short or corrupted file) removes the part file and raises `FtpError`: ArduPilot
loads ``*.lua`` at boot, so a bad upload never sits under the script's name. Each request is
retried on silence with its own sequence number, which a server answers from its last reply
(ArduPilot does).
"""

from __future__ import annotations

import asyncio
import posixpath
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from cropduster.link.codec import mavlink as M
from cropduster.link.codec import new_mavlink
from cropduster.onboard.ftp_codec import MAX_DATA, Frame, Nak, Op, ap_crc32, path_data

PART_SUFFIX = ".part"


class FtpError(RuntimeError):
    """An FTP request failed (a NAK, no reply, or an upload whose CRC does not match)."""

    def __init__(self, what: str, nak: Nak | None = None) -> None:
        super().__init__(what if nak is None else f"{what}: NAK {nak.name}")
        self.nak = nak


class FtpChannel(Protocol):
    """FTP payloads to and from one vehicle (FILE_TRANSFER_PROTOCOL messages)."""

    def send(self, payload: bytes) -> None:
        """Send one 251-byte FTP payload to the vehicle."""

    async def receive(self, timeout_s: float) -> bytes | None:
        """The next FTP payload from the vehicle addressed to us; None after ``timeout_s``."""


@dataclass(frozen=True)
class UploadResult:
    """What an upload did: the remote path, the file's size and CRC, and whether it was sent
    (False: the vehicle already held this very file)."""

    path: str
    size: int
    crc: int
    uploaded: bool


class MavlinkFtpChannel:
    """An `FtpChannel` over raw MAVLink bytes: ``write`` sends bytes to the vehicle, `feed`
    takes the bytes that come back (FILE_TRANSFER_PROTOCOL addressed to us is kept)."""

    def __init__(
        self,
        write: Callable[[bytes], None],
        target_system: int,
        target_component: int = 1,
        *,
        system_id: int = 255,
        component_id: int = 190,
    ) -> None:
        self.write = write
        self.target = (target_system, target_component)
        self.mav = new_mavlink(system_id, component_id)
        self.ours = (system_id, component_id)
        self.inbox: asyncio.Queue[bytes] = asyncio.Queue()

    def feed(self, data: bytes) -> None:
        """Bytes from the vehicle: FTP payloads addressed to us go to the inbox."""
        for msg in self.mav.parse_buffer(data) or ():
            if msg.get_msgId() != M.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL:
                continue
            if (msg.target_system, msg.target_component) in (
                self.ours,
                (self.ours[0], 0),
            ) and msg.get_srcSystem() == self.target[0]:
                self.inbox.put_nowait(bytes(msg.payload))

    def send(self, payload: bytes) -> None:
        """One FTP payload to the vehicle, as a FILE_TRANSFER_PROTOCOL frame."""
        self.mav.send(self.mav.file_transfer_protocol_encode(0, *self.target, list(payload)))
        self.write(self.mav.file.take())

    async def receive(self, timeout_s: float) -> bytes | None:
        """The next FTP payload for us; None after ``timeout_s``."""
        try:
            return await asyncio.wait_for(self.inbox.get(), timeout_s)
        except TimeoutError:
            return None


class FtpClient:
    """Request/reply MAVLink FTP over a channel: one request in flight, retried on silence."""

    def __init__(self, channel: FtpChannel, *, timeout_s: float = 1.0, retries: int = 5) -> None:
        self.channel = channel
        self.timeout_s = timeout_s
        self.retries = retries
        self.seq = 0
        self.session = 0
        self.requests: list[Op] = []  # every opcode sent, retries excluded (what an upload cost)

    async def request(self, op: Op, data: bytes = b"", offset: int = 0, size: int = -1) -> Frame:
        """Send one request and return its ACK; FtpError on a NAK or no reply. ``size``: the
        header's size when it is not the data's length (ReadFile: the bytes wanted)."""
        frame = Frame(self.seq, self.session, op, 0, offset, data, size=size)
        self.requests.append(op)
        payload = frame.pack()
        want = (self.seq + 1) & 0xFFFF
        for _ in range(self.retries + 1):
            self.channel.send(payload)
            reply = await self._reply(want, op)
            if reply is not None:
                self.seq = (want + 1) & 0xFFFF
                if reply.opcode == Op.NAK:
                    raise FtpError(f"{op.name} {data[:60]!r}", reply.nak)
                return reply
        raise FtpError(f"{op.name}: no reply after {self.retries + 1} tries")

    async def _reply(self, seq: int, op: Op) -> Frame | None:
        """The reply numbered ``seq`` to ``op`` within the timeout (others are stale)."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.timeout_s
        while (left := deadline - loop.time()) > 0:
            raw = await self.channel.receive(left)
            if raw is None:
                return None
            reply = Frame.unpack(raw)
            if reply.seq == seq and reply.req_opcode == op and reply.opcode in (Op.ACK, Op.NAK):
                return reply  # anything else is a stale reply to an earlier request
        return None

    async def reset(self) -> None:
        """ResetSessions: close whatever sessions a previous client left open."""
        await self.request(Op.RESET_SESSIONS)
        self.session = 0

    async def crc32(self, path: str) -> int | None:
        """The remote file's CRC (ArduPilot's), None if there is no such file."""
        try:
            reply = await self.request(Op.CALC_FILE_CRC32, path_data(path))
        except FtpError as exc:
            if exc.nak in (Nak.FILE_NOT_FOUND, Nak.FAIL_ERRNO):
                return None
            raise
        return int.from_bytes(reply.data[:4], "little")

    async def remove(self, path: str, *, missing_ok: bool = True) -> None:
        """RemoveFile (a missing file is fine unless ``missing_ok`` is False)."""
        try:
            await self.request(Op.REMOVE_FILE, path_data(path))
        except FtpError as exc:
            if not (missing_ok and exc.nak in (Nak.FILE_NOT_FOUND, Nak.FAIL_ERRNO)):
                raise

    async def make_dir(self, path: str) -> None:
        """CreateDirectory (one that exists already, NAK FileExists, is fine)."""
        try:
            await self.request(Op.CREATE_DIRECTORY, path_data(path))
        except FtpError as exc:
            if exc.nak != Nak.FILE_EXISTS:
                raise

    async def rename(self, old: str, new: str) -> None:
        """Rename ``old`` to ``new`` (ArduPilot's FAT refuses an existing ``new``)."""
        await self.request(Op.RENAME, path_data(old, new))

    async def write_file(self, path: str, data: bytes) -> None:
        """CreateFile (truncating), WriteFile chunk by chunk, TerminateSession."""
        reply = await self.request(Op.CREATE_FILE, path_data(path))
        self.session = reply.session
        try:
            for offset in range(0, len(data), MAX_DATA):
                await self.request(Op.WRITE_FILE, data[offset : offset + MAX_DATA], offset)
        finally:
            await self.request(Op.TERMINATE_SESSION)
            self.session = 0

    async def read_file(self, path: str) -> bytes:
        """OpenFileRO, ReadFile to the end, TerminateSession."""
        reply = await self.request(Op.OPEN_FILE_RO, path_data(path))
        self.session = reply.session
        size = int.from_bytes(reply.data[:4], "little")
        out = bytearray()
        try:
            while len(out) < size:
                try:
                    chunk = await self.request(Op.READ_FILE, b"", len(out), size=MAX_DATA)
                except FtpError as exc:
                    if exc.nak == Nak.EOF:
                        break
                    raise
                if not chunk.data:
                    break
                out += chunk.data
        finally:
            await self.request(Op.TERMINATE_SESSION)
            self.session = 0
        return bytes(out)

    async def upload(self, data: bytes, path: str) -> UploadResult:
        """Put ``data`` at ``path`` unless it is already there, proved by CRC (module doc)."""
        crc = ap_crc32(data)
        await self.reset()
        if await self.crc32(path) == crc:
            return UploadResult(path, len(data), crc, uploaded=False)
        part = path + PART_SUFFIX
        try:
            await self.write_file(part, data)
        except FtpError as exc:
            folder = posixpath.dirname(path)
            if exc.nak != Nak.FILE_NOT_FOUND or not folder:
                raise
            await self.make_dir(folder)
            await self.write_file(part, data)
        got = await self.crc32(part)
        if got != crc:
            await self.remove(part)
            shown = "none" if got is None else f"{got:08X}"
            raise FtpError(
                f"upload of {path} refused: the vehicle's copy has CRC {shown}, "
                f"the file {crc:08X} ({len(data)} bytes)"
            )
        await self.remove(path)
        await self.rename(part, path)
        if await self.crc32(path) != crc:
            raise FtpError(f"upload of {path}: CRC changed after the rename")
        return UploadResult(path, len(data), crc, uploaded=True)
