"""A MAVLink FTP server over one folder, as ArduPilot's GCS_FTP serves its filesystem, so the
emulator can take uploads into its ``scripts/`` folder (https://mavlink.io/en/services/ftp.html).

`FtpServer.handle` maps one request payload to its reply payloads (one, or a BurstReadFile's
run of them): one open file at a time (another open gives NoSessionsAvailable) under the
session id the client chose, which replies echo; replies numbered request + 1 (a burst's next
ones + 2, + 3, ...) with req_opcode set; a repeated request (same sequence number as the last)
answered again from the last replies without acting twice; NAK codes as ArduPilot's GCS_FTP
(FailErrno with the errno, except ENOENT -> FileNotFound and EEXIST -> FileExists;
FileNotFound for a session with no open file, InvalidDataSize, EOF; Fail for TruncateFile,
unknown opcodes and a file opened the other way). CRCs are
ArduPilot's (`ap_crc32`). Paths are relative to the folder (a leading "/" is dropped) and may
not leave it.
"""

from __future__ import annotations

import errno
import os
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from cropduster.onboard.ftp_codec import MAX_DATA, Frame, Nak, Op, ap_crc32


@dataclass
class _Session:
    """The one open file: its session id, path, whether it is written, and the handle."""

    sid: int
    path: Path
    writing: bool
    handle: BinaryIO


class FtpServer:
    """MAVLink FTP requests against the files under ``root``."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root).resolve()
        self.root.mkdir(parents=True, exist_ok=True)
        self.session: _Session | None = None
        self.last: tuple[int, list[bytes]] | None = None  # (request seq, its replies)
        self.handled: list[Op | int] = []  # each request acted on (repeats excluded)

    # -- entry point

    def handle(self, payload: bytes | bytearray | list[int]) -> list[bytes]:
        """The reply payloads to one request payload."""
        req = Frame.unpack(payload)
        if self.last is not None and self.last[0] == req.seq:
            return self.last[1]  # a retry of the request just answered
        self.handled.append(Op(req.opcode) if req.opcode in Op._value2member_map_ else req.opcode)
        if req.opcode == Op.BURST_READ_FILE:
            out = [f.pack() for f in self._burst(req)]
        else:
            try:
                op, offset, data = self._dispatch(req)
                reply = Frame(req.seq + 1, req.session, op, req.opcode, offset, data)
            except _Refused as exc:
                reply = Frame(req.seq + 1, req.session, Op.NAK, req.opcode, 0, exc.data)
            out = [reply.pack()]
        self.last = (req.seq, out)
        return out

    def _dispatch(self, req: Frame) -> tuple[Op, int, bytes]:
        """(reply opcode, offset, data) of a request, or _Refused."""
        handler = _HANDLERS.get(req.opcode)
        if handler is None:
            raise _Refused(Nak.FAIL)  # ArduPilot NAKs TruncateFile and unknown opcodes so
        return handler(self, req)

    # -- paths and sessions

    def _path(self, req: Frame, index: int = 0) -> Path:
        """The ``index``-th NUL-separated path of a request, inside the root."""
        names = req.data.split(b"\0")
        if not req.data or index >= len(names) or not names[index]:
            raise _Refused(Nak.INVALID_DATA_SIZE)
        name = names[index].decode("ascii", errors="replace").lstrip("/")
        path = (self.root / name).resolve()
        if path != self.root and self.root not in path.parents:
            raise _Refused(Nak.FAIL_ERRNO, errno.EACCES)
        return path

    def _open(self, req: Frame, path: Path, writing: bool) -> tuple[Op, int, bytes]:
        """Open the session's file (writing truncates); the ACK carries the file's size."""
        if self.session is not None:
            raise _Refused(Nak.NO_SESSIONS_AVAILABLE)
        try:
            handle = open(path, "wb" if writing else "rb")  # noqa: SIM115 (held by the session)
        except FileNotFoundError:
            raise _Refused(Nak.FILE_NOT_FOUND) from None
        except OSError as exc:
            raise _Refused(Nak.FAIL_ERRNO, exc.errno or errno.EIO) from None
        self.session = _Session(req.session, path, writing, handle)
        size = 0 if writing else path.stat().st_size
        return Op.ACK, 0, size.to_bytes(4, "little")

    def _session(self, req: Frame, writing: bool) -> _Session:
        """The open file of the request's session (none: FileNotFound; opened the other way:
        Fail), as ArduPilot, where another session id is another session, with no file."""
        s = self.session
        if s is None or req.session != s.sid:
            raise _Refused(Nak.FILE_NOT_FOUND)
        if s.writing != writing:
            raise _Refused(Nak.FAIL)
        return s

    def close(self) -> None:
        """Close the open session, if any."""
        if self.session is not None:
            self.session.handle.close()
            self.session = None

    # -- the operations

    def _terminate(self, req: Frame) -> tuple[Op, int, bytes]:
        """TerminateSession: close the session's file (ACKed even with none open)."""
        if self.session is not None and req.session == self.session.sid:
            self.close()
        return Op.ACK, 0, b""

    def _reset(self, req: Frame) -> tuple[Op, int, bytes]:
        self.close()
        return Op.ACK, 0, b""

    def _open_ro(self, req: Frame) -> tuple[Op, int, bytes]:
        return self._open(req, self._path(req), writing=False)

    def _create(self, req: Frame) -> tuple[Op, int, bytes]:
        return self._open(req, self._path(req), writing=True)

    def _read(self, req: Frame) -> tuple[Op, int, bytes]:
        s = self._session(req, writing=False)
        s.handle.seek(req.offset)
        data = s.handle.read(min(MAX_DATA, req.size))  # ArduPilot reads what was asked
        if not data:
            raise _Refused(Nak.EOF)
        return Op.ACK, req.offset, data

    def _burst(self, req: Frame) -> list[Frame]:
        """BurstReadFile: chunks of ``size`` (0: 239) bytes from ``offset`` to the end of the
        file, numbered on from request + 1, the last marked burst_complete; a NAK EOF when the
        burst starts at or reaches the end on a chunk boundary (as ArduPilot, up to 2000)."""
        try:
            s = self._session(req, writing=False)
        except _Refused as exc:
            return [Frame(req.seq + 1, req.session, Op.NAK, req.opcode, 0, exc.data)]
        want = MAX_DATA if req.size == 0 else min(req.size, MAX_DATA)
        s.handle.seek(req.offset)
        out, offset = [], req.offset
        for i in range(2000):
            data = s.handle.read(want)
            seq = req.seq + 1 + i
            if not data:
                out.append(Frame(seq, req.session, Op.NAK, req.opcode, offset, bytes([Nak.EOF])))
                break
            short = len(data) < want
            out.append(Frame(seq, req.session, Op.ACK, req.opcode, offset, data, int(short)))
            offset += len(data)
            if short:
                break
        return out

    def _write(self, req: Frame) -> tuple[Op, int, bytes]:
        s = self._session(req, writing=True)
        s.handle.seek(req.offset)
        s.handle.write(self.stored(req.offset, req.data))
        s.handle.flush()
        return Op.ACK, req.offset, b""

    def stored(self, offset: int, data: bytes) -> bytes:
        """What a WriteFile of ``data`` at ``offset`` puts on the medium (all of it; a test
        server overrides this to corrupt or drop writes)."""
        return data

    def _remove(self, req: Frame) -> tuple[Op, int, bytes]:
        path = self._path(req)
        try:
            if path.is_dir():
                path.rmdir()
            else:
                path.unlink()
        except FileNotFoundError:
            raise _Refused(Nak.FILE_NOT_FOUND) from None
        except OSError as exc:
            raise _Refused(Nak.FAIL_ERRNO, exc.errno or errno.EIO) from None
        return Op.ACK, 0, b""

    def _mkdir(self, req: Frame) -> tuple[Op, int, bytes]:
        path = self._path(req)
        if path.exists():
            raise _Refused(Nak.FILE_EXISTS)
        path.mkdir(parents=False)
        return Op.ACK, 0, b""

    def _rename(self, req: Frame) -> tuple[Op, int, bytes]:
        old, new = self._path(req, 0), self._path(req, 1)
        if not old.exists():
            raise _Refused(Nak.FILE_NOT_FOUND)
        if new.exists():
            raise _Refused(Nak.FAIL_ERRNO, errno.EEXIST)  # FAT's f_rename will not overwrite
        shutil.move(old, new)
        return Op.ACK, 0, b""

    def _crc(self, req: Frame) -> tuple[Op, int, bytes]:
        """CalcFileCRC32: ArduPilot's CRC of the whole file, 4 bytes little-endian."""
        path = self._path(req)
        if not path.is_file():
            raise _Refused(Nak.FAIL_ERRNO, errno.ENOENT)  # ArduPilot: AP::FS().crc32 failed
        crc = 0
        with open(path, "rb") as fh:
            while chunk := fh.read(4096):
                crc = ap_crc32(chunk, crc)
        return Op.ACK, 0, crc.to_bytes(4, "little")

    def _list(self, req: Frame) -> tuple[Op, int, bytes]:
        """ListDirectory from entry ``offset``: "F<name>\t<size>" and "D<name>", NUL-ended."""
        path = self._path(req) if req.data.strip(b"\0") not in (b"", b"/") else self.root
        if not path.is_dir():
            raise _Refused(Nak.FILE_NOT_FOUND)
        entries = sorted(os.scandir(path), key=lambda e: e.name)[req.offset :]
        if not entries:
            raise _Refused(Nak.EOF)
        out = b""
        for e in entries:
            item = (f"D{e.name}" if e.is_dir() else f"F{e.name}\t{e.stat().st_size}").encode() + b"\0"
            if len(out) + len(item) > MAX_DATA:
                break
            out += item
        return Op.ACK, req.offset, out


class _Refused(Exception):
    """A request answered with a NAK (its error code, and the errno after FailErrno)."""

    def __init__(self, code: Nak, err: int | None = None) -> None:
        super().__init__(code.name)
        if code == Nak.FAIL_ERRNO and err in _ERRNO_CODES:  # ArduPilot names these two
            code, err = _ERRNO_CODES[err], None
        self.data = bytes([code]) if err is None else bytes([code, err & 0xFF])


_ERRNO_CODES = {errno.ENOENT: Nak.FILE_NOT_FOUND, errno.EEXIST: Nak.FILE_EXISTS}


_HANDLERS: dict[int, Callable[[FtpServer, Frame], tuple[Op, int, bytes]]] = {  # by opcode
    Op.TERMINATE_SESSION: FtpServer._terminate,
    Op.RESET_SESSIONS: FtpServer._reset,
    Op.LIST_DIRECTORY: FtpServer._list,
    Op.OPEN_FILE_RO: FtpServer._open_ro,
    Op.READ_FILE: FtpServer._read,
    Op.CREATE_FILE: FtpServer._create,
    Op.WRITE_FILE: FtpServer._write,
    Op.REMOVE_FILE: FtpServer._remove,
    Op.CREATE_DIRECTORY: FtpServer._mkdir,
    Op.REMOVE_DIRECTORY: FtpServer._remove,
    Op.RENAME: FtpServer._rename,
    Op.CALC_FILE_CRC32: FtpServer._crc,
}
