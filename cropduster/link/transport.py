"""Byte transports for vehicle links, named by connection strings as pymavlink and MAVProxy spell
them: ``tcp:HOST:PORT``, ``udpin:HOST:PORT`` (listen; reply to the last sender),
``udpout:HOST:PORT`` (send to; read replies), or a serial device ``/dev/ttyUSB0[,BAUD]``
(telemetry radios; default 57600 baud; pyserial).

A transport moves bytes only: framing, signing and logging are the link's job. Incoming data goes
to the ``on_bytes`` callback (called in the event loop); ``send`` never blocks the loop for long.
``resolve_connection`` is the check before anything connects: the string parses and its host
resolves.
"""

from __future__ import annotations

import asyncio
import contextlib
import ipaddress
import re
import socket
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from cropduster.errors import LinkError

DEFAULT_BAUD = 57600
# a DNS host name: dot-separated labels of letters, digits, '-' and '_' (no '/', no scheme)
_HOST_NAME = re.compile(r"[A-Za-z0-9_]([A-Za-z0-9_-]{0,62})(\.[A-Za-z0-9_]([A-Za-z0-9_-]{0,62}))*\.?")


@dataclass(frozen=True)
class Endpoint:
    """A parsed connection string: ``kind`` is tcp, udpin, udpout or serial."""

    kind: str
    host: str = ""
    port: int = 0
    device: str = ""
    baud: int = DEFAULT_BAUD

    def __str__(self) -> str:
        """The endpoint as a connection string."""
        if self.kind == "serial":
            return f"{self.device},{self.baud}"
        return f"{self.kind}:{self.host}:{self.port}"


def parse_connection(text: str) -> Endpoint:
    """Parse a connection string; a ValueError names the string and what is wrong with it."""
    s = text.strip()
    kind, sep, rest = s.partition(":")
    if sep and kind in ("tcp", "udpin", "udpout", "udp"):
        host, sep2, port_s = rest.rpartition(":")
        if not sep2 or not host:
            raise ValueError(f"connection {text!r}: expected {kind}:HOST:PORT")
        try:
            port = int(port_s)
        except ValueError:
            raise ValueError(f"connection {text!r}: port {port_s!r} is not an integer") from None
        if not 0 <= port <= 65535:
            raise ValueError(f"connection {text!r}: port {port} outside 0..65535")
        _check_host(text, kind, host)
        return Endpoint("udpin" if kind == "udp" else kind, host=host, port=port)
    if s.startswith("/") or s.upper().startswith("COM"):
        device, _, baud_s = s.partition(",")
        baud = DEFAULT_BAUD
        if baud_s:
            try:
                baud = int(baud_s)
            except ValueError:
                raise ValueError(f"connection {text!r}: baud {baud_s!r} is not an integer") from None
            if baud <= 0:
                raise ValueError(f"connection {text!r}: baud {baud} must be positive")
        return Endpoint("serial", device=device, baud=baud)
    raise ValueError(
        f"connection {text!r}: expected tcp:HOST:PORT, udpin:HOST:PORT, udpout:HOST:PORT "
        "or a serial device such as /dev/ttyUSB0,57600"
    )


def _check_host(text: str, kind: str, host: str) -> None:
    """A ValueError naming ``host`` unless it is an IP address or a host name."""
    with contextlib.suppress(ValueError):
        ipaddress.ip_address(host)
        return
    if len(host) <= 253 and _HOST_NAME.fullmatch(host):
        return
    hint = f" (write {kind}:HOST:PORT, without '//')" if host.startswith("/") else ""
    raise ValueError(f"connection {text!r}: host {host!r} is not an IP address or a host name{hint}")


def resolve_connection(text: str) -> Endpoint:
    """``parse_connection``, and the host of a network endpoint resolved (a blocking lookup:
    call it before connecting); a ValueError names the string and what is wrong with it."""
    ep = parse_connection(text)
    if ep.kind == "serial":
        return ep
    try:
        socket.getaddrinfo(ep.host, ep.port)
    except (OSError, UnicodeError) as exc:
        why = getattr(exc, "strerror", None) or str(exc)
        raise ValueError(f"connection {text!r}: host {ep.host!r} does not resolve ({why})") from None
    return ep


class Transport:
    """Base: ``open()``, ``send(bytes)``, ``close()``; received bytes go to ``on_bytes``."""

    def __init__(self, endpoint: Endpoint, on_bytes: Callable[[bytes], None]) -> None:
        self.endpoint = endpoint
        self.on_bytes = on_bytes
        self.closed = False
        self.sent_bytes = 0
        self.unsent = 0  # frames dropped because there was nowhere (yet) to send them

    async def open(self) -> None:
        """Open the connection (LinkError when it cannot be)."""
        raise NotImplementedError

    def send(self, data: bytes) -> None:
        """Send ``data`` (counted in ``unsent`` when there is nowhere to send it yet)."""
        raise NotImplementedError

    async def close(self) -> None:
        """Close the connection (never raises)."""
        self.closed = True


class TcpTransport(Transport):
    """A TCP client (``tcp:``): SITL's and the emulator's serial-over-TCP ports."""

    _reader: asyncio.StreamReader
    _writer: asyncio.StreamWriter | None = None
    _task: asyncio.Task[None] | None = None

    async def open(self) -> None:
        """Open the connection (LinkError when it cannot be)."""
        ep = self.endpoint
        try:
            self._reader, self._writer = await asyncio.open_connection(ep.host, ep.port)
        except OSError as exc:
            raise LinkError(f"connection {ep}: {exc.strerror or exc}") from None
        self._task = asyncio.get_running_loop().create_task(self._read())

    async def _read(self) -> None:
        """Received bytes to ``on_bytes`` until the peer closes."""
        while True:
            try:
                data = await self._reader.read(65536)
            except (ConnectionError, OSError):
                data = b""
            if not data:
                self.closed = True
                return
            self.on_bytes(data)

    def send(self, data: bytes) -> None:
        """Send ``data`` (counted in ``unsent`` when there is nowhere to send it yet)."""
        w = self._writer
        if w is None or self.closed or w.is_closing():
            self.unsent += 1
            return
        w.write(data)
        self.sent_bytes += len(data)

    async def close(self) -> None:
        """Close the connection (never raises)."""
        self.closed = True
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await self._task
        if self._writer is not None:
            self._writer.close()
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self._writer.wait_closed(), 2.0)


class _Datagrams(asyncio.DatagramProtocol):
    """Received datagrams to the owning UdpTransport (udpin: the sender becomes the peer)."""

    def __init__(self, owner: UdpTransport) -> None:
        self.owner = owner

    def datagram_received(self, data: bytes, addr: tuple[str | Any, int]) -> None:
        """A datagram to the owner (udpin: its sender becomes the peer)."""
        self.owner.peer = addr if self.owner.endpoint.kind == "udpin" else self.owner.peer
        self.owner.on_bytes(data)


class UdpTransport(Transport):
    """``udpin:`` binds and answers whoever sent last; ``udpout:`` sends to a fixed address."""

    peer: tuple[str | Any, int] | None = None
    _dg: asyncio.DatagramTransport | None = None

    async def open(self) -> None:
        """Open the connection (LinkError when it cannot be)."""
        ep = self.endpoint
        loop = asyncio.get_running_loop()
        try:
            if ep.kind == "udpin":
                self._dg, _ = await loop.create_datagram_endpoint(
                    lambda: _Datagrams(self), local_addr=(ep.host, ep.port)
                )
            else:
                self.peer = (ep.host, ep.port)
                self._dg, _ = await loop.create_datagram_endpoint(
                    lambda: _Datagrams(self), remote_addr=self.peer
                )
        except OSError as exc:
            raise LinkError(f"connection {ep}: {exc.strerror or exc}") from None

    @property
    def local_port(self) -> int:
        """The bound port (useful with ``udpin:127.0.0.1:0``)."""
        return self._dg.get_extra_info("sockname")[1] if self._dg is not None else 0

    def send(self, data: bytes) -> None:
        """Send ``data`` (counted in ``unsent`` when there is nowhere to send it yet)."""
        if self._dg is None or self.closed or self.peer is None:
            self.unsent += 1
            return
        if self.endpoint.kind == "udpin":
            self._dg.sendto(data, self.peer)
        else:
            self._dg.sendto(data)
        self.sent_bytes += len(data)

    async def close(self) -> None:
        """Close the connection (never raises)."""
        self.closed = True
        if self._dg is not None:
            self._dg.close()


class SerialTransport(Transport):
    """A serial device (telemetry radio) read by the event loop's reader on its descriptor."""

    _ser: Any = None  # a pyserial Serial (pyserial has no type information)

    async def open(self) -> None:
        """Open the connection (LinkError when it cannot be)."""
        import serial  # pyserial: a runtime dependency for exactly this

        ep = self.endpoint
        try:
            self._ser = serial.Serial(ep.device, ep.baud, timeout=0, write_timeout=2.0)
        except (serial.SerialException, OSError) as exc:
            raise LinkError(f"connection {ep}: {exc}") from None
        asyncio.get_running_loop().add_reader(self._ser.fileno(), self._readable)

    def _readable(self) -> None:
        """Read what the device has (a device gone closes the transport)."""
        try:
            data = self._ser.read(self._ser.in_waiting or 1)
        except Exception:  # device gone (radio unplugged): stop reading, keep the service up
            data = b""
        if not data:
            self.closed = True
            with contextlib.suppress(Exception):
                asyncio.get_running_loop().remove_reader(self._ser.fileno())
            return
        self.on_bytes(data)

    def send(self, data: bytes) -> None:
        """Send ``data`` (counted in ``unsent`` when there is nowhere to send it yet)."""
        if self._ser is None or self.closed:
            self.unsent += 1
            return
        try:
            self._ser.write(data)
            self.sent_bytes += len(data)
        except Exception:
            self.unsent += 1

    async def close(self) -> None:
        """Close the connection (never raises)."""
        if self._ser is not None and not self.closed:
            with contextlib.suppress(Exception):
                asyncio.get_running_loop().remove_reader(self._ser.fileno())
        self.closed = True
        if self._ser is not None:
            with contextlib.suppress(Exception):
                self._ser.close()


def make_transport(endpoint: Endpoint, on_bytes: Callable[[bytes], None]) -> Transport:
    """The transport of ``endpoint``'s kind, its received bytes going to ``on_bytes``."""
    cls = {"tcp": TcpTransport, "udpin": UdpTransport, "udpout": UdpTransport, "serial": SerialTransport}[
        endpoint.kind
    ]
    return cls(endpoint, on_bytes)
