"""The MAVLink FTP protocol's payload (FILE_TRANSFER_PROTOCOL.payload, 251 bytes), its opcodes
and NAK codes, and ArduPilot's file CRC (https://mavlink.io/en/services/ftp.html).

Header, little-endian: seq uint16, session uint8, opcode uint8, size uint8, req_opcode uint8,
burst_complete uint8, padding uint8, offset uint32, then up to 239 data bytes. A reply carries
the request's sequence number + 1 and its opcode in req_opcode; a NAK's data[0] is the error
(data[1] the errno after FailErrno).
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from enum import IntEnum

PAYLOAD_LEN = 251
HEADER = struct.Struct("<HBBBBBxI")
MAX_DATA = PAYLOAD_LEN - HEADER.size  # 239


class Op(IntEnum):
    """FTP opcodes (MAV_FTP_OPCODE)."""

    NONE = 0
    TERMINATE_SESSION = 1
    RESET_SESSIONS = 2
    LIST_DIRECTORY = 3
    OPEN_FILE_RO = 4
    READ_FILE = 5
    CREATE_FILE = 6
    WRITE_FILE = 7
    REMOVE_FILE = 8
    CREATE_DIRECTORY = 9
    REMOVE_DIRECTORY = 10
    OPEN_FILE_WO = 11
    TRUNCATE_FILE = 12
    RENAME = 13
    CALC_FILE_CRC32 = 14
    BURST_READ_FILE = 15
    ACK = 128
    NAK = 129


class Nak(IntEnum):
    """NAK error codes (MAV_FTP_ERR)."""

    NONE = 0
    FAIL = 1
    FAIL_ERRNO = 2
    INVALID_DATA_SIZE = 3
    INVALID_SESSION = 4
    NO_SESSIONS_AVAILABLE = 5
    EOF = 6
    UNKNOWN_COMMAND = 7
    FILE_EXISTS = 8
    FILE_PROTECTED = 9
    FILE_NOT_FOUND = 10


@dataclass(frozen=True)
class Frame:
    """One FTP payload, decoded. ``size`` is the header's size field: the data's length
    (-1 when packing: take it from ``data``), or for ReadFile the number of bytes wanted."""

    seq: int
    session: int
    opcode: int
    req_opcode: int = 0
    offset: int = 0
    data: bytes = b""
    burst_complete: int = 0
    size: int = -1

    def pack(self) -> bytes:
        """The 251-byte payload (data zero-padded)."""
        if len(self.data) > MAX_DATA:
            raise ValueError(f"{len(self.data)} data bytes: an FTP payload carries {MAX_DATA}")
        size = len(self.data) if self.size < 0 else self.size
        head = HEADER.pack(
            self.seq & 0xFFFF,
            self.session & 0xFF,
            self.opcode,
            size,
            self.req_opcode,
            self.burst_complete,
            self.offset & 0xFFFFFFFF,
        )
        return (head + self.data).ljust(PAYLOAD_LEN, b"\0")

    @classmethod
    def unpack(cls, payload: bytes | bytearray | list[int]) -> Frame:
        """Decode a payload (MAVLink 2 may deliver it trimmed of trailing zeros)."""
        raw = bytes(payload).ljust(PAYLOAD_LEN, b"\0")
        seq, session, opcode, size, req_opcode, burst, offset = HEADER.unpack_from(raw)
        return cls(
            seq,
            session,
            opcode,
            req_opcode,
            offset,
            raw[HEADER.size : HEADER.size + min(size, MAX_DATA)],
            burst,
            size,
        )

    @property
    def nak(self) -> Nak | None:
        """The NAK's error code, None for any other frame."""
        if self.opcode != Op.NAK:
            return None
        code = self.data[0] if self.data else Nak.FAIL
        return Nak(code) if code in Nak._value2member_map_ else Nak.FAIL


def ap_crc32(data: bytes, crc: int = 0) -> int:
    """ArduPilot's file CRC (AP_Filesystem::crc32, crc_crc32): the reflected CRC-32 table
    (0xEDB88320) started from 0 with no final XOR -- not zlib.crc32, which starts from and
    XORs with 0xFFFFFFFF. Chainable: ap_crc32(b, ap_crc32(a)) == ap_crc32(a + b)."""
    return zlib.crc32(data, crc ^ 0xFFFFFFFF) ^ 0xFFFFFFFF


def path_data(*paths: str) -> bytes:
    """The data of a request naming paths: one path, or two separated by a NUL (Rename)."""
    data = b"\0".join(p.encode("ascii") for p in paths)
    if len(data) > MAX_DATA - 1:
        raise ValueError(f"path {paths!r} is too long for an FTP request")
    return data
