"""MAVLink FTP: the planner's client (cropduster.onboard.ftp) against the emulator's server
(cropduster_sim.ftp_server), as MAVLink 2 FILE_TRANSFER_PROTOCOL frames through a real loopback
TCP connection: an upload arrives intact and CRC-checked, a corrupted or short one is refused and
never lands under the script's name, an identical second upload sends nothing, lost replies are
retried without acting twice; the codec and the server's NAKs."""

from __future__ import annotations

import asyncio
import contextlib
import socket
import threading
from pathlib import Path

import pytest

from cropduster.link.codec import connect, new_mavlink
from cropduster.link.codec import mavlink as M
from cropduster.onboard import SCRIPT_NAME, SCRIPT_PATH
from cropduster.onboard.ftp import FtpClient, FtpError, MavlinkFtpChannel
from cropduster.onboard.ftp_codec import MAX_DATA, Frame, Nak, Op, ap_crc32, path_data
from cropduster_sim.ftp_server import FtpServer

REMOTE = f"scripts/{SCRIPT_NAME}"
SCRIPT = SCRIPT_PATH.read_bytes()


def bitwise_crc32(data: bytes) -> int:
    """ArduPilot's crc_crc32 from 0, bit by bit (reflected polynomial 0xEDB88320)."""
    crc = 0
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = (crc >> 1) ^ (0xEDB88320 if crc & 1 else 0)
    return crc


class Corrupting(FtpServer):
    """A medium that flips one byte of the write at ``offset``."""

    def __init__(self, root: Path, offset: int) -> None:
        super().__init__(root)
        self.at = offset

    def stored(self, offset: int, data: bytes) -> bytes:
        if offset == self.at:
            return bytes([data[0] ^ 0xFF]) + data[1:]
        return data


class Short(FtpServer):
    """A medium that loses the last write (a short file)."""

    def __init__(self, root: Path, size: int) -> None:
        super().__init__(root)
        self.last_offset = (size - 1) // MAX_DATA * MAX_DATA

    def stored(self, offset: int, data: bytes) -> bytes:
        return b"" if offset == self.last_offset else data


async def _vehicle(server: FtpServer, reader, writer, drop_first: set[int]) -> None:
    """The vehicle's side of the TCP connection: FTP requests to ``server``, replies back;
    the first reply to each opcode in ``drop_first`` is lost."""
    mav = new_mavlink(1, 1)
    while data := await reader.read(4096):
        for msg in mav.parse_buffer(data) or ():
            if msg.get_msgId() != M.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL:
                continue
            replies = server.handle(msg.payload)
            opcode = Frame.unpack(msg.payload).opcode
            if opcode in drop_first:
                drop_first.discard(opcode)
                continue
            for reply in replies:
                mav.send(
                    mav.file_transfer_protocol_encode(
                        0, msg.get_srcSystem(), msg.get_srcComponent(), list(reply)
                    )
                )
            writer.write(mav.file.take())
            await writer.drain()


async def _session(server: FtpServer, work, drop_first: set[int] | None = None):
    """Run ``work(client)`` against ``server`` over a loopback TCP connection."""
    drops = set(drop_first or ())
    tasks = []

    async def accept(reader, writer):
        tasks.append(asyncio.current_task())
        with contextlib.suppress(ConnectionError):
            await _vehicle(server, reader, writer, drops)

    srv = await asyncio.start_server(accept, "127.0.0.1", 0)
    port = srv.sockets[0].getsockname()[1]
    reader, writer = await asyncio.open_connection("127.0.0.1", port)
    channel = MavlinkFtpChannel(writer.write, target_system=1)

    async def pump():
        while data := await reader.read(4096):
            channel.feed(data)

    feeder = asyncio.create_task(pump())
    try:
        return await work(FtpClient(channel, timeout_s=0.3))
    finally:
        feeder.cancel()
        writer.close()
        srv.close()
        await srv.wait_closed()


def run(server: FtpServer, work, drop_first: set[int] | None = None):
    return asyncio.run(_session(server, work, drop_first))


def test_an_upload_arrives_intact_and_a_second_identical_one_sends_nothing(tmp_path):
    server = FtpServer(tmp_path)
    (tmp_path / "scripts").mkdir()
    first = run(server, lambda c: c.upload(SCRIPT, REMOTE))
    assert first.uploaded and first.size == len(SCRIPT) and first.crc == ap_crc32(SCRIPT)
    assert (tmp_path / REMOTE).read_bytes() == SCRIPT
    assert sorted(p.name for p in (tmp_path / "scripts").iterdir()) == [SCRIPT_NAME]
    writes = server.handled.count(Op.WRITE_FILE)
    assert writes == -(-len(SCRIPT) // MAX_DATA)

    server.handled.clear()

    async def again(client):
        result = await client.upload(SCRIPT, REMOTE)
        return result, list(client.requests)

    second, sent = run(server, again)
    assert not second.uploaded and second.crc == first.crc
    assert sent == [Op.RESET_SESSIONS, Op.CALC_FILE_CRC32]
    assert Op.CREATE_FILE not in server.handled and Op.WRITE_FILE not in server.handled


def test_a_vehicle_without_the_scripts_folder_gets_it_made_and_the_file_lands(tmp_path):
    """ArduCopter 4.7 SITL, measured on a fresh folder (tests/onboard/test_onboard_sitl.py):
    CreateFile in a missing folder is NAK FileNotFound, CreateDirectory ACK, and again NAK
    FileExists; the emulator's server answers the same, and the client makes the folder once."""
    server = FtpServer(tmp_path)
    assert _ask(server, 0, Op.CREATE_FILE, path_data("probe/x")).nak == Nak.FILE_NOT_FOUND
    assert _ask(server, 2, Op.CREATE_DIRECTORY, path_data("probe")).opcode == Op.ACK
    assert _ask(server, 4, Op.CREATE_DIRECTORY, path_data("probe")).nak == Nak.FILE_EXISTS

    async def upload(client):
        result = await client.upload(SCRIPT, REMOTE)
        return result, list(client.requests)

    result, sent = run(server, upload)
    assert result.uploaded and (tmp_path / REMOTE).read_bytes() == SCRIPT
    assert sent[:5] == [
        Op.RESET_SESSIONS,
        Op.CALC_FILE_CRC32,
        Op.CREATE_FILE,
        Op.CREATE_DIRECTORY,
        Op.CREATE_FILE,
    ]
    assert sent.count(Op.CREATE_DIRECTORY) == 1
    assert sorted(p.name for p in (tmp_path / "scripts").iterdir()) == [SCRIPT_NAME]  # no part file left


def test_a_folder_the_vehicle_cannot_make_is_the_uploads_error(tmp_path):
    """Only a missing folder is made: a folder's path taken by a file is the upload's error
    (its NAK named), and nothing lands."""
    server = FtpServer(tmp_path)
    (tmp_path / "scripts").write_bytes(b"not a folder")
    with pytest.raises(FtpError, match="NAK"):
        run(server, lambda c: c.upload(SCRIPT, REMOTE))
    assert (tmp_path / "scripts").read_bytes() == b"not a folder"


def test_a_changed_file_is_uploaded_over_the_old_one(tmp_path):
    server = FtpServer(tmp_path)
    (tmp_path / "scripts").mkdir()
    (tmp_path / REMOTE).write_bytes(b"-- an older guard\n")
    result = run(server, lambda c: c.upload(SCRIPT, REMOTE))
    assert result.uploaded and (tmp_path / REMOTE).read_bytes() == SCRIPT


@pytest.mark.parametrize(
    "make",
    [lambda root: Corrupting(root, 2 * MAX_DATA), lambda root: Short(root, len(SCRIPT))],
    ids=["wrong CRC", "short file"],
)
def test_a_corrupted_upload_is_refused_and_never_lands(tmp_path, make):
    server = make(tmp_path)
    (tmp_path / "scripts").mkdir()
    old = b"-- the guard that was there\n"
    (tmp_path / REMOTE).write_bytes(old)
    with pytest.raises(FtpError, match="refused"):
        run(server, lambda c: c.upload(SCRIPT, REMOTE))
    assert (tmp_path / REMOTE).read_bytes() == old  # the old script stays, whole
    assert sorted(p.name for p in (tmp_path / "scripts").iterdir()) == [SCRIPT_NAME]


def test_lost_replies_are_retried_and_acted_on_once(tmp_path):
    server = FtpServer(tmp_path)
    (tmp_path / "scripts").mkdir()
    result = run(
        server, lambda c: c.upload(SCRIPT, REMOTE), drop_first={Op.CREATE_FILE, Op.WRITE_FILE, Op.RENAME}
    )
    assert result.uploaded and (tmp_path / REMOTE).read_bytes() == SCRIPT
    assert server.handled.count(Op.CREATE_FILE) == 1
    assert server.handled.count(Op.RENAME) == 1


def test_read_back_through_open_and_read(tmp_path):
    server = FtpServer(tmp_path)
    (tmp_path / "scripts").mkdir()
    (tmp_path / REMOTE).write_bytes(SCRIPT)
    assert run(server, lambda c: c.read_file(REMOTE)) == SCRIPT


def test_the_crc_is_ardupilots():
    assert ap_crc32(b"123456789") == bitwise_crc32(b"123456789")
    assert ap_crc32(SCRIPT) == bitwise_crc32(SCRIPT)
    assert ap_crc32(SCRIPT[100:], ap_crc32(SCRIPT[:100])) == ap_crc32(SCRIPT)
    assert ap_crc32(b"") == 0


def test_the_payload_round_trips_and_tolerates_trimming():
    f = Frame(65535, 1, Op.WRITE_FILE, 0, 4_000_000, b"abc\0")
    raw = f.pack()
    assert len(raw) == 251
    assert Frame.unpack(raw) == Frame(65535, 1, Op.WRITE_FILE, 0, 4_000_000, b"abc\0", size=4)
    assert Frame.unpack(raw.rstrip(b"\0")) == Frame.unpack(raw)
    wanted = Frame.unpack(Frame(3, 1, Op.READ_FILE, size=MAX_DATA).pack())
    assert (wanted.size, wanted.data) == (MAX_DATA, bytes(MAX_DATA))
    with pytest.raises(ValueError):
        Frame(0, 0, Op.WRITE_FILE, data=bytes(MAX_DATA + 1)).pack()


def _ask(
    server: FtpServer, seq: int, op: Op, data: bytes = b"", session: int = 0, offset: int = 0, size: int = -1
) -> Frame:
    return Frame.unpack(server.handle(Frame(seq, session, op, 0, offset, data, size=size).pack())[0])


def test_the_server_naks_like_ardupilot(tmp_path):
    server = FtpServer(tmp_path)
    (tmp_path / "a.lua").write_bytes(b"x" * 300)
    (tmp_path / "sub").mkdir()
    r = _ask(server, 0, Op.TRUNCATE_FILE, path_data("a.lua"))  # not served, as ArduPilot
    assert (r.opcode, r.nak, r.seq, r.req_opcode) == (Op.NAK, Nak.FAIL, 1, Op.TRUNCATE_FILE)
    assert _ask(server, 2, Op.OPEN_FILE_RO, path_data("missing.lua")).nak == Nak.FILE_NOT_FOUND
    assert _ask(server, 4, Op.OPEN_FILE_RO, path_data("../../etc/passwd")).nak == Nak.FAIL_ERRNO
    assert _ask(server, 6, Op.WRITE_FILE, b"zz", session=1).nak == Nak.FILE_NOT_FOUND  # none open
    assert _ask(server, 8, Op.CALC_FILE_CRC32, b"").nak == Nak.INVALID_DATA_SIZE
    ok = _ask(server, 10, Op.OPEN_FILE_RO, path_data("/a.lua"), session=1)
    assert ok.opcode == Op.ACK and int.from_bytes(ok.data, "little") == 300 and ok.session == 1
    assert _ask(server, 11, Op.WRITE_FILE, b"zz", session=1).nak == Nak.FAIL  # opened to read
    assert _ask(server, 12, Op.CREATE_FILE, path_data("b.lua")).nak == Nak.NO_SESSIONS_AVAILABLE
    chunk = _ask(server, 14, Op.READ_FILE, session=1, offset=239, size=MAX_DATA)
    assert chunk.data == b"x" * 61 and chunk.offset == 239
    assert _ask(server, 15, Op.READ_FILE, session=1, offset=0, size=5).data == b"xxxxx"
    assert _ask(server, 16, Op.READ_FILE, session=1, offset=300, size=MAX_DATA).nak == Nak.EOF
    assert _ask(server, 18, Op.TERMINATE_SESSION, session=1).opcode == Op.ACK
    listing = _ask(server, 20, Op.LIST_DIRECTORY, path_data("/"))
    assert listing.data.split(b"\0")[:2] == [b"Fa.lua\t300", b"Dsub"]
    assert _ask(server, 22, Op.LIST_DIRECTORY, path_data("/"), offset=2).nak == Nak.EOF
    crc = _ask(server, 24, Op.CALC_FILE_CRC32, path_data("a.lua"))
    assert int.from_bytes(crc.data, "little") == bitwise_crc32(b"x" * 300)
    assert _ask(server, 26, Op.REMOVE_FILE, path_data("a.lua")).opcode == Op.ACK
    assert _ask(server, 28, Op.REMOVE_FILE, path_data("a.lua")).nak == Nak.FILE_NOT_FOUND
    again = _ask(server, 28, Op.REMOVE_FILE, path_data("a.lua"))  # a retry: the same reply
    assert again.nak == Nak.FILE_NOT_FOUND and server.handled.count(Op.REMOVE_FILE) == 2


def test_a_burst_read_streams_the_file_in_numbered_chunks(tmp_path):
    server = FtpServer(tmp_path)
    (tmp_path / "b.bin").write_bytes(bytes(range(256)) * 2)  # 512 bytes: 239 + 239 + 34
    assert _ask(server, 0, Op.OPEN_FILE_RO, path_data("b.bin"), session=2).opcode == Op.ACK
    burst = [Frame.unpack(r) for r in server.handle(Frame(2, 2, Op.BURST_READ_FILE).pack())]
    assert [(f.seq, f.opcode, f.offset, len(f.data), f.burst_complete) for f in burst] == [
        (3, Op.ACK, 0, 239, 0),
        (4, Op.ACK, 239, 239, 0),
        (5, Op.ACK, 478, 34, 1),
    ]
    assert b"".join(f.data for f in burst) == (tmp_path / "b.bin").read_bytes()
    at_end = [Frame.unpack(r) for r in server.handle(Frame(6, 2, Op.BURST_READ_FILE, offset=512).pack())]
    assert [(f.seq, f.nak) for f in at_end] == [(7, Nak.EOF)]


class ThreadedVehicle:
    """The emulator's FTP server behind a plain TCP socket on a thread, for a blocking client."""

    def __init__(self, server: FtpServer) -> None:
        self.server = server
        self.sock = socket.create_server(("127.0.0.1", 0))
        self.port = self.sock.getsockname()[1]
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._serve, daemon=True)
        self.thread.start()

    def _serve(self) -> None:
        conn, _ = self.sock.accept()
        conn.settimeout(0.1)
        mav = new_mavlink(1, 1)
        with conn:
            while not self.stop.is_set():
                try:
                    data = conn.recv(4096)
                except TimeoutError:
                    continue
                if not data:
                    return
                for msg in mav.parse_buffer(data) or ():
                    if msg.get_msgId() == M.MAVLINK_MSG_ID_FILE_TRANSFER_PROTOCOL:
                        for reply in self.server.handle(msg.payload):
                            mav.send(
                                mav.file_transfer_protocol_encode(
                                    0, msg.get_srcSystem(), msg.get_srcComponent(), list(reply)
                                )
                            )
                        conn.sendall(mav.file.take())

    def close(self) -> None:
        self.stop.set()
        self.thread.join(5)
        self.sock.close()


def test_pymavlinks_mavftp_client_is_served(tmp_path):
    """A real peer: pymavlink's own MAVFTP client (MAVProxy's ftp module) puts, checks, lists,
    burst-reads and removes a file on the emulator's server."""
    from pymavlink.mavftp import MAVFTP, MAVFTPSettings
    from pymavlink.mavftp import FtpError as MavftpError

    settings = MAVFTPSettings(
        [  # its defaults, but a quicker idle detection on a local link
            ("debug", int, 0),
            ("pkt_loss_tx", int, 0),
            ("pkt_loss_rx", int, 0),
            ("max_backlog", int, 5),
            ("burst_read_size", int, 80),
            ("write_size", int, 80),
            ("write_qsize", int, 5),
            ("idle_detection_time", float, 0.8),
            ("read_retry_time", float, 0.6),
            ("retry_time", float, 0.5),
        ]
    )

    (tmp_path / "scripts").mkdir()
    local = tmp_path / "upload.lua"
    local.write_bytes(SCRIPT)
    vehicle = ThreadedVehicle(FtpServer(tmp_path / "vehicle"))
    (tmp_path / "vehicle" / "scripts").mkdir()
    conn = connect(f"tcp:127.0.0.1:{vehicle.port}", source_system=255, source_component=190)
    try:
        ftp = MAVFTP(conn, 1, 1, settings=settings)
        ftp.cmd_put([str(local), REMOTE])
        assert ftp.process_ftp_reply("CreateFile", timeout=10).error_code == MavftpError.Success
        assert (tmp_path / "vehicle" / REMOTE).read_bytes() == SCRIPT
        assert ftp.cmd_crc([REMOTE]).error_code == MavftpError.Success
        listing = ftp.cmd_list(["scripts"])
        assert SCRIPT_NAME in {e.name for e in listing.directory_listing or []}
        assert ftp.read_sector(REMOTE, 0, len(SCRIPT)) == SCRIPT
        assert ftp.cmd_rm([REMOTE]).error_code == MavftpError.Success
        assert not (tmp_path / "vehicle" / REMOTE).exists()
    finally:
        conn.close()
        vehicle.close()
