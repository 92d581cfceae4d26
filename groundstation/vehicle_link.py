"""The ground station's MAVLink 2 link to one vehicle, on the agent's ``MavlinkLink``.

``agent.vehicle.link.MavlinkLink`` does the transports (udpout, udpin, tcp, serial), the
framing and signing; ``agent.vehicle.commands.CommandSender`` the COMMAND_LONG exchange. This
adds what a ground station needs on top: a GCS HEARTBEAT at 1 Hz (so that a vehicle that
answers its clients keeps answering us), learning the vehicle's sysid and autopilot, and
waiting for the next message that matches a test. Every valid frame is also handed, raw, to
an optional ``on_frame`` callback (the recorder writes those to a tlog).
"""

from __future__ import annotations

import asyncio
import contextlib
from typing import Callable

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from agent.vehicle.commands import CommandSender
from agent.vehicle.errors import CommandError, CommandRejected, LinkUrlError
from agent.vehicle.inbox import Inbox
from agent.vehicle.link import MavlinkLink
from agent.vehicle.urls import parse_url
from groundstation.errors import GroundStationError

GCS_SYSID = 255  # the conventional ground-station sysid
GCS_COMPID = mavlink2.MAV_COMP_ID_MISSIONPLANNER
HEARTBEAT_PERIOD_S = 1.0


class VehicleLinkError(GroundStationError):
    """A vehicle that cannot be reached or does not answer."""


class CommandRefused(VehicleLinkError):
    """The vehicle answered a command with a result other than ACCEPTED (``result``)."""

    def __init__(self, text: str, result: int) -> None:
        super().__init__(text)
        self.result = result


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
        from groundstation.swarmspec import default_vehicle_ports

        return [f"udpout://{host}:{port}" for port in default_vehicle_ports(count)]
    raise BadVehicleUrl("say which vehicles: --vehicles URL,... or --count N")


class VehicleLink:
    """One vehicle: ``await open()``, ``send(msg)``, ``await recv(test, timeout_s)``, ``close()``."""

    def __init__(self, url: str, on_frame: Callable[[bytes], None] | None = None,
                 signing_key: bytes | None = None) -> None:
        try:
            self._link = MavlinkLink(url, source_system=GCS_SYSID, source_component=GCS_COMPID,
                                     signing_key=signing_key)
        except LinkUrlError as exc:
            raise BadVehicleUrl(str(exc)) from exc
        self.url = self._link.url
        self.source_system = GCS_SYSID
        self._link.add_listener(self._on_msg)
        self.last_statustext = ""  # explains a refused command
        self.peer_signs = False  # the vehicle signs its frames (so it wants ours signed too)
        self.signing = signing_key is not None
        self._commands = CommandSender(self._link, lambda: (self.sysid or 0, self.compid or 1),
                                       detail=lambda: self.last_statustext)
        self._on_frame = on_frame
        self._heartbeat_task: asyncio.Task | None = None
        self._inbox = Inbox(source=lambda: self.sysid)
        self._keeping = True  # messages go to the inbox for recv
        self.sysid: int | None = None
        self.compid: int | None = None
        self.autopilot: int | None = None

    async def open(self) -> None:
        await self._link.open()
        self._heartbeat_task = asyncio.create_task(self._heartbeats(), name=f"gcs heartbeat {self.url}")

    async def close(self) -> None:
        if self._heartbeat_task is not None:
            self._heartbeat_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._heartbeat_task
        await self._link.close()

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
        self._link.send(msg)

    def _on_msg(self, msg) -> None:
        frame = bytes(msg.get_msgbuf())
        if self._on_frame is not None:
            self._on_frame(frame)
        if frame[:1] == b"\xfd" and len(frame) > 2 and frame[2] & mavlink2.MAVLINK_IFLAG_SIGNED:
            self.peer_signs = True
        if (msg.get_type() == "HEARTBEAT" and self.sysid is None and msg.get_srcComponent() == 1
                and msg.type != mavlink2.MAV_TYPE_GCS):
            self.sysid, self.compid, self.autopilot = msg.get_srcSystem(), 1, msg.autopilot
        if msg.get_type() == "STATUSTEXT" and msg.get_srcSystem() == self.sysid:
            self.last_statustext = str(msg.text).rstrip("\x00")
        if self._keeping:
            self._inbox.put(msg)

    def stop_keeping(self) -> None:
        """Keep no more messages for ``recv`` (which then finds none), for a user that wants
        only ``on_frame`` from now on: a recorder would otherwise wake a task for every
        frame just to throw the message away (a fifth of its CPU on the vehicle side,
        measured). The link goes on learning, heartbeating and calling ``on_frame``."""
        self._keeping = False
        self._inbox.drain()

    async def recv(self, test: Callable[[object], bool], timeout_s: float):
        """The next message from the vehicle for which ``test(msg)`` holds, or None on timeout."""
        return await self._inbox.recv(test, timeout_s)

    def drain(self) -> None:
        """Forget what arrived so far (stale answers of an earlier exchange)."""
        self._inbox.drain()

    async def wait_heartbeat(self, timeout_s: float) -> None:
        """Wait until the vehicle's autopilot heartbeat has been seen (sets sysid, autopilot)."""
        if self.sysid is not None:
            return
        msg = await self.recv(lambda m: self.sysid is not None, timeout_s)
        if msg is None:
            hint = "is it running, is the URL right"
            hint += ", is the signing key its own?" if self.signing else \
                ", or does it want signed frames (--signing-key)?"
            raise VehicleLinkError(f"{self.url}: no HEARTBEAT from a vehicle within {timeout_s:g} s ({hint})")

    @property
    def is_ardupilot(self) -> bool:
        return self.autopilot == mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA

    async def command(self, command: int, *params: float, timeout_s: float = 1.0, retries: int = 3) -> None:
        """COMMAND_LONG to the autopilot, accepted, or VehicleLinkError saying why not."""
        if self.sysid is None:
            raise VehicleLinkError(f"{self.url}: not connected (no heartbeat seen yet)")
        name = mavlink2.enums["MAV_CMD"][command].name if command in mavlink2.enums["MAV_CMD"] else str(command)
        try:
            await self._commands.long(command, params, timeout_s=timeout_s, retries=retries)
        except CommandRejected as exc:
            raise CommandRefused(f"{self.url}: {name}: {exc}", exc.result) from exc
        except CommandError as exc:
            raise VehicleLinkError(f"{self.url}: {name}: {exc}") from exc
