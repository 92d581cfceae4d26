"""The ground station's MAVLink 2 link to one vehicle, over any of the agent's transports.

The bytes move through ``agent.vehicle.transports`` (udpout, udpin, tcp, serial); this module
adds the MAVLink framing (pymavlink's v2 dialect driven directly, no mavutil globals), a GCS
HEARTBEAT at 1 Hz so that a vehicle that answers its clients keeps answering us, and waiting
for the next message that matches a test. Every complete frame is also handed, raw, to an
optional ``on_frame`` callback (the recorder writes those to a tlog).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
from typing import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from agent.vehicle.errors import LinkUrlError
from agent.vehicle.transports import Transport, make_transport
from agent.vehicle.urls import parse_url
from groundstation.errors import GroundStationError

log = logging.getLogger(__name__)

GCS_SYSID = 255
GCS_COMPID = mavlink2.MAV_COMP_ID_MISSIONPLANNER
HEARTBEAT_PERIOD_S = 1.0


class VehicleLinkError(GroundStationError):
    """A vehicle that cannot be reached or does not answer."""


class BadVehicleUrl(VehicleLinkError, ValueError):
    """A vehicle URL that cannot be parsed."""


def vehicle_urls(vehicles: str | None, count: int | None, host: str = "127.0.0.1") -> list[str]:
    """URLs from ``--vehicles URL,...`` or ``--count N`` (simvehicle's default ports)."""
    if vehicles:
        urls = [u.strip() for u in vehicles.split(",") if u.strip()]
        for url in urls:
            try:
                parse_url(url)
            except LinkUrlError as exc:
                raise BadVehicleUrl(str(exc)) from exc
        if not urls:
            raise BadVehicleUrl("--vehicles is empty")
        return urls
    if count is not None:
        if count < 1:
            raise BadVehicleUrl("--count must be at least 1")
        return [f"udpout://{host}:{14560 + 10 * i}" for i in range(count)]
    raise BadVehicleUrl("say which vehicles: --vehicles URL,... or --count N")


class VehicleLink:
    """One vehicle: ``await open()``, ``send(msg)``, ``await recv(test, timeout_s)``, ``close()``."""

    def __init__(self, url: str, on_frame: Callable[[bytes], None] | None = None) -> None:
        try:
            self.url = parse_url(url)
        except LinkUrlError as exc:
            raise BadVehicleUrl(str(exc)) from exc
        self._mav = mavlink2.MAVLink(None, srcSystem=GCS_SYSID, srcComponent=GCS_COMPID)
        self._mav.robust_parsing = True  # garbage on the wire is skipped, never raised
        self._on_frame = on_frame
        self._transport: Transport | None = None
        self._heartbeat_task: asyncio.Task | None = None
        self._queue: asyncio.Queue = asyncio.Queue(maxsize=4096)
        self.sysid: int | None = None
        self.compid: int | None = None
        self.autopilot: int | None = None

    async def open(self) -> None:
        self._transport = make_transport(self.url, self._on_data)
        await self._transport.open()
        self._heartbeat_task = asyncio.create_task(self._heartbeats(), name=f"gcs heartbeat {self.url}")

    async def close(self) -> None:
        if self._heartbeat_task is not None:
            self._heartbeat_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._heartbeat_task
        if self._transport is not None:
            await self._transport.close()

    async def __aenter__(self) -> "VehicleLink":
        await self.open()
        return self

    async def __aexit__(self, *exc) -> None:
        await self.close()

    async def _heartbeats(self) -> None:
        beat = mavlink2.MAVLink_heartbeat_message(
            mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, mavlink2.MAV_STATE_ACTIVE, 3
        )
        while True:
            self.send(beat)
            await asyncio.sleep(HEARTBEAT_PERIOD_S)

    def send(self, msg) -> None:
        if self._transport is not None:
            self._transport.send(msg.pack(self._mav))

    def _on_data(self, data: bytes, source: object) -> None:
        try:
            messages = self._mav.parse_buffer(data) or []
        except mavlink2.MAVError:  # robust_parsing makes this rare; a bad datagram is dropped
            return
        if messages and self._transport is not None:
            self._transport.accept_source(source)
        for msg in messages:
            if msg.get_type() == "BAD_DATA":
                continue
            if self._on_frame is not None:
                self._on_frame(bytes(msg.get_msgbuf()))
            if (msg.get_type() == "HEARTBEAT" and self.sysid is None and msg.get_srcComponent() == 1
                    and msg.type != mavlink2.MAV_TYPE_GCS):
                self.sysid, self.compid, self.autopilot = msg.get_srcSystem(), 1, msg.autopilot
            if self._queue.full():
                self._queue.get_nowait()  # nobody is waiting for old traffic
            self._queue.put_nowait(msg)

    async def recv(self, test: Callable[[object], bool], timeout_s: float):
        """The next message from the vehicle for which ``test(msg)`` holds, or None on timeout."""
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while True:
            remaining = deadline - loop.time()
            if remaining <= 0:
                return None
            try:
                msg = await asyncio.wait_for(self._queue.get(), remaining)
            except asyncio.TimeoutError:
                return None
            if self.sysid is not None and msg.get_srcSystem() != self.sysid:
                continue
            if test(msg):
                return msg

    def drain(self) -> None:
        """Forget what arrived so far (stale answers of an earlier exchange)."""
        while not self._queue.empty():
            self._queue.get_nowait()

    async def wait_heartbeat(self, timeout_s: float) -> None:
        """Wait until the vehicle's autopilot heartbeat has been seen (sets sysid, autopilot)."""
        msg = await self.recv(lambda m: m.get_type() == "HEARTBEAT" and m.get_srcComponent() == 1
                              and m.type != mavlink2.MAV_TYPE_GCS, timeout_s)
        if msg is None:
            raise VehicleLinkError(f"{self.url}: no HEARTBEAT from a vehicle within {timeout_s:g} s "
                                   "(is it running, and is the URL right?)")

    @property
    def is_ardupilot(self) -> bool:
        return self.autopilot == mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA

    async def command(self, command: int, *params: float, timeout_s: float = 1.0, retries: int = 3) -> int:
        """COMMAND_LONG to the autopilot; the MAV_RESULT of its COMMAND_ACK.

        Re-sent with an increasing ``confirmation`` while no ACK comes, as the protocol says.
        """
        if self.sysid is None:
            raise VehicleLinkError(f"{self.url}: not connected (no heartbeat seen yet)")
        p = list(params) + [0.0] * (7 - len(params))
        for confirmation in range(retries + 1):
            self.send(mavlink2.MAVLink_command_long_message(self.sysid, self.compid or 1, command,
                                                            confirmation, *p))
            ack = await self.recv(lambda m: m.get_type() == "COMMAND_ACK" and m.command == command
                                  and m.result != mavlink2.MAV_RESULT_IN_PROGRESS, timeout_s)
            if ack is not None:
                return ack.result
        raise VehicleLinkError(f"{self.url}: no COMMAND_ACK for command {command} after {retries + 1} tries")
