"""Byte transports under a MAVLink link: UDP (out and in), TCP and serial, all on asyncio.

A transport moves raw bytes only. It calls ``on_data(data, source)`` for every chunk it
receives and never raises out of ``send``: a vehicle that is away simply does not get the
bytes. Stream transports (TCP, serial) reconnect by themselves until closed, so a lost
link heals without the layers above doing anything but waiting for heartbeats.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import socket
import termios
import tty
from abc import ABC, abstractmethod
from typing import Callable

from agent.vehicle.errors import LinkUrlError, VehicleError
from agent.vehicle.urls import LinkUrl

log = logging.getLogger(__name__)

OnData = Callable[[bytes, object], None]

RECONNECT_MIN_S = 0.2
RECONNECT_MAX_S = 2.0
MAX_TCP_BACKLOG_BYTES = 256 * 1024  # beyond this a stalled peer loses frames instead of our memory


class Transport(ABC):
    """Moves bytes to and from one vehicle endpoint."""

    def __init__(self, url: LinkUrl, on_data: OnData) -> None:
        self.url = url
        self._on_data = on_data
        self.reconnects = 0

    @abstractmethod
    async def open(self) -> None:
        """Start moving bytes (stream transports keep (re)connecting in the background)."""

    @abstractmethod
    def send(self, data: bytes) -> bool:
        """Send if possible now; returns False when the bytes were dropped."""

    @abstractmethod
    async def close(self) -> None:
        """Stop for good and release the socket or device."""

    @property
    @abstractmethod
    def connected(self) -> bool:
        """True while bytes can be sent (a known peer, an open stream)."""

    def accept_source(self, source: object) -> None:
        """The link found valid MAVLink from ``source``: answer there (udpin only)."""


class _Datagrams(asyncio.DatagramProtocol):
    def __init__(self, on_data: OnData) -> None:
        self._on_data = on_data

    def datagram_received(self, data: bytes, addr) -> None:
        self._on_data(data, addr)

    def error_received(self, exc: Exception) -> None:
        # ICMP port unreachable while the vehicle is down: expected, and not fatal.
        log.debug("udp error: %s", exc)


class UdpOutTransport(Transport):
    """We send to HOST:PORT from an ephemeral port; the vehicle answers that port."""

    def __init__(self, url: LinkUrl, on_data: OnData) -> None:
        super().__init__(url, on_data)
        self._transport: asyncio.DatagramTransport | None = None

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        self._transport, _ = await loop.create_datagram_endpoint(
            lambda: _Datagrams(self._on_data), remote_addr=(self.url.host, self.url.port)
        )

    def send(self, data: bytes) -> bool:
        if self._transport is None or self._transport.is_closing():
            return False
        self._transport.sendto(data)
        return True

    async def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    @property
    def connected(self) -> bool:
        return self._transport is not None and not self._transport.is_closing()


class UdpInTransport(Transport):
    """We bind HOST:PORT and answer the address of the latest valid frame (PX4 style)."""

    def __init__(self, url: LinkUrl, on_data: OnData) -> None:
        super().__init__(url, on_data)
        self._transport: asyncio.DatagramTransport | None = None
        self.peer: object | None = None

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        try:
            self._transport, _ = await loop.create_datagram_endpoint(
                lambda: _Datagrams(self._on_data), local_addr=(self.url.host, self.url.port)
            )
        except OSError as exc:
            raise VehicleError(f"cannot listen on {self.url}: {exc}") from exc

    @property
    def local_port(self) -> int:
        """The bound port (useful when the URL asked for port 0 in tests)."""
        assert self._transport is not None
        return self._transport.get_extra_info("sockname")[1]

    def accept_source(self, source: object) -> None:
        if source != self.peer:
            if self.peer is not None:
                self.reconnects += 1
            log.info("udpin %s: vehicle now at %s", self.url, source)
            self.peer = source

    def send(self, data: bytes) -> bool:
        if self._transport is None or self._transport.is_closing() or self.peer is None:
            return False
        self._transport.sendto(data, self.peer)
        return True

    async def close(self) -> None:
        if self._transport is not None:
            self._transport.close()
            self._transport = None

    @property
    def connected(self) -> bool:
        return self.peer is not None and self._transport is not None


class _ReconnectingStream(Transport):
    """Shared (re)connect loop of TCP and serial: connect, read until it breaks, back off."""

    def __init__(self, url: LinkUrl, on_data: OnData) -> None:
        super().__init__(url, on_data)
        self._task: asyncio.Task | None = None
        self._closing = False
        self._ever_connected = False

    async def open(self) -> None:
        self._closing = False
        self._task = asyncio.create_task(self._run(), name=f"transport {self.url}")

    async def _run(self) -> None:
        delay_s = RECONNECT_MIN_S
        while not self._closing:
            try:
                await self._connect()
            except (OSError, asyncio.TimeoutError) as exc:
                log.debug("%s: connect failed: %s", self.url, exc)
            else:
                if self._ever_connected:
                    self.reconnects += 1
                self._ever_connected = True
                delay_s = RECONNECT_MIN_S
                try:
                    await self._pump()
                except (OSError, asyncio.IncompleteReadError) as exc:
                    log.info("%s: link broke: %s", self.url, exc)
                finally:
                    self._disconnect()
            if not self._closing:
                await asyncio.sleep(delay_s)
                delay_s = min(RECONNECT_MAX_S, delay_s * 2)

    @abstractmethod
    async def _connect(self) -> None: ...

    @abstractmethod
    async def _pump(self) -> None:
        """Read until the stream ends (return) or fails (raise OSError)."""

    @abstractmethod
    def _disconnect(self) -> None: ...

    async def close(self) -> None:
        self._closing = True
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
            self._task = None
        self._disconnect()


class TcpTransport(_ReconnectingStream):
    """TCP client (ArduPilot SITL serves MAVLink on tcp 5760)."""

    def __init__(self, url: LinkUrl, on_data: OnData) -> None:
        super().__init__(url, on_data)
        self._reader: asyncio.StreamReader | None = None
        self._writer: asyncio.StreamWriter | None = None

    async def _connect(self) -> None:
        self._reader, self._writer = await asyncio.wait_for(
            asyncio.open_connection(self.url.host, self.url.port), timeout=2.0
        )
        sock = self._writer.get_extra_info("socket")
        if sock is not None:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)  # setpoints must not wait for Nagle

    async def _pump(self) -> None:
        assert self._reader is not None
        while True:
            data = await self._reader.read(65536)
            if not data:
                return
            self._on_data(data, None)

    def _disconnect(self) -> None:
        if self._writer is not None:
            self._writer.close()
        self._reader = self._writer = None

    def send(self, data: bytes) -> bool:
        writer = self._writer
        if writer is None or writer.is_closing():
            return False
        if writer.transport.get_write_buffer_size() > MAX_TCP_BACKLOG_BYTES:
            return False
        writer.write(data)
        return True

    @property
    def connected(self) -> bool:
        return self._writer is not None and not self._writer.is_closing()


class SerialTransport(_ReconnectingStream):
    """A tty in raw mode at the URL's baud rate, read through the event loop's selector."""

    def __init__(self, url: LinkUrl, on_data: OnData) -> None:
        super().__init__(url, on_data)
        self._speed = getattr(termios, f"B{url.baud}", None)
        if self._speed is None:
            raise LinkUrlError(f"{url}: baud rate {url.baud} is not supported by this system's termios")
        self._fd: int | None = None
        self._broken: asyncio.Future | None = None

    async def _connect(self) -> None:
        fd = os.open(self.url.device, os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
        try:
            tty.setraw(fd)
            attrs = termios.tcgetattr(fd)
            attrs[2] = (attrs[2] | termios.CLOCAL | termios.CREAD) & ~termios.CRTSCTS
            attrs[4] = attrs[5] = self._speed
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
        except (OSError, termios.error) as exc:
            os.close(fd)
            raise OSError(f"cannot configure {self.url.device}: {exc}") from exc
        self._fd = fd

    async def _pump(self) -> None:
        loop = asyncio.get_running_loop()
        self._broken = loop.create_future()
        loop.add_reader(self._fd, self._readable)
        try:
            await self._broken
        finally:
            loop.remove_reader(self._fd)

    def _readable(self) -> None:
        try:
            data = os.read(self._fd, 4096)
        except BlockingIOError:
            return
        except OSError as exc:
            self._fail(exc)
            return
        if not data:  # hang-up: the device went away
            self._fail(OSError(f"{self.url.device} hung up"))
            return
        self._on_data(data, None)

    def _fail(self, exc: Exception) -> None:
        if self._broken is not None and not self._broken.done():
            self._broken.set_exception(exc)

    def _disconnect(self) -> None:
        if self._fd is not None:
            with contextlib.suppress(OSError):
                os.close(self._fd)
            self._fd = None

    def send(self, data: bytes) -> bool:
        if self._fd is None:
            return False
        try:
            return os.write(self._fd, data) == len(data)
        except BlockingIOError:
            return False  # the UART is full: a late setpoint is worse than a dropped one
        except OSError as exc:
            self._fail(exc)
            return False

    @property
    def connected(self) -> bool:
        return self._fd is not None


TRANSPORTS: dict[str, type[Transport]] = {
    "udpout": UdpOutTransport,
    "udpin": UdpInTransport,
    "tcp": TcpTransport,
    "serial": SerialTransport,
}


def make_transport(url: LinkUrl, on_data: OnData) -> Transport:
    return TRANSPORTS[url.scheme](url, on_data)
