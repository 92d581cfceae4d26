"""The MAVLink mission protocol, client side: one implementation for the ground station's
direct links and for an agent carrying a mission to its own vehicle.

Upload: MISSION_COUNT -> (MISSION_REQUEST_INT n -> MISSION_ITEM_INT n)* -> MISSION_ACK.
Download: MISSION_REQUEST_LIST -> MISSION_COUNT -> (MISSION_REQUEST_INT n -> MISSION_ITEM_INT n)*
-> our MISSION_ACK. Clear: MISSION_CLEAR_ALL -> MISSION_ACK.
As the protocol says, the client re-sends its last message when the answer does not come
within a timeout (1.5 s, 5 retries by default) and answers a repeated request again.

Layout on the vehicle: ArduPilot keeps home as item 0 (whatever is uploaded there, a download
gives its current home back); PX4 holds only the items. :func:`wire_items` and
:func:`flown_items` convert between the items flown (plus a home) and that layout.

The functions work on any :class:`MissionLink`: the ground station's
``groundstation.vehicle_link.VehicleLink``, or :class:`VehicleMissionLink`, the mission
traffic of an agent's :class:`agent.vehicle.vehicle.Vehicle`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from agent.vehicle.errors import VehicleError
from agent.vehicle.inbox import Inbox

# MAV_FRAME values a route can be written in; the *_INT spellings are the same frames
# (MISSION_ITEM_INT carries integers anyway) and vehicles answer with the plain ones.
FRAME_GLOBAL = 0  # altitude AMSL
FRAME_MISSION = 2  # command without a position
FRAME_GLOBAL_RELATIVE_ALT = 3  # altitude above home
FRAME_ALIASES = {5: FRAME_GLOBAL, 6: FRAME_GLOBAL_RELATIVE_ALT}
MAV_CMD_NAV_WAYPOINT = 16

ITEM_TIMEOUT_S = 1.5
RETRIES = 5
MISSION = mavlink2.MAV_MISSION_TYPE_MISSION


def has_location(command: int) -> bool:
    """True for a MAV_CMD whose x, y, z are a position."""
    entry = mavlink2.enums["MAV_CMD"].get(command)
    return bool(entry is not None and getattr(entry, "has_location", False))


@dataclass(frozen=True)
class MissionItem:
    """One item exactly as MISSION_ITEM_INT carries it (``x``/``y``: degrees x 1e7).

    ``where`` says where the item came from ("line 4", "item 2") for error messages and takes
    no part in comparisons.
    """

    frame: int
    command: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int
    y: int
    z: float
    autocontinue: int = 1
    where: str = field(default="", compare=False)

    @property
    def has_position(self) -> bool:
        """True for a command with a location that is given (0, 0 means "where it is now")."""
        return has_location(self.command) and (self.x != 0 or self.y != 0)

    @property
    def lat_deg(self) -> float:
        return self.x / 1e7

    @property
    def lon_deg(self) -> float:
        return self.y / 1e7


def home_item(home: tuple[float, float, float] | None) -> MissionItem:
    """Item 0 of an ArduPilot mission or a WPL file: home (0, 0, 0 when unknown)."""
    lat, lon, alt = home if home is not None else (0.0, 0.0, 0.0)
    return MissionItem(frame=FRAME_GLOBAL, command=MAV_CMD_NAV_WAYPOINT, param1=0.0, param2=0.0,
                       param3=0.0, param4=0.0, x=int(round(lat * 1e7)), y=int(round(lon * 1e7)), z=float(alt))


class MissionTransferError(VehicleError):
    """An upload, download or clear that did not complete.

    ``transient`` is True when trying again may work (no answer, a transfer the vehicle gave
    up on); False when the vehicle refused what it was sent.
    """

    def __init__(self, text: str, transient: bool = True) -> None:
        super().__init__(text)
        self.transient = transient


class UploadUnconfirmed(MissionTransferError):
    """Every item went out but no MISSION_ACK came: only a read-back can tell the outcome."""


@dataclass(frozen=True)
class Progress:
    """Where a transfer is: ``done`` of ``total`` items."""

    done: int
    total: int


OnProgress = Callable[[Progress], None]


def _result_name(value: int) -> str:
    entry = mavlink2.enums["MAV_MISSION_RESULT"].get(value)
    return entry.name if entry is not None else str(value)


class MissionLink(Protocol):
    """What the protocol needs of a link to one vehicle."""

    url: object
    sysid: int | None  # the vehicle's (None: no heartbeat seen yet)
    compid: int | None
    source_system: int  # ours: the vehicle addresses its answers to it

    @property
    def is_ardupilot(self) -> bool: ...

    def send(self, msg) -> object: ...

    async def recv(self, test: Callable[[object], bool], timeout_s: float): ...

    def drain(self) -> None: ...


def _target(link: MissionLink) -> tuple[int, int]:
    if link.sysid is None:
        raise MissionTransferError(f"{link.url}: not connected (no heartbeat seen yet)")
    return link.sysid, link.compid or 1


def _item_msg(link: MissionLink, seq: int, item: MissionItem):
    system, component = _target(link)
    return mavlink2.MAVLink_mission_item_int_message(
        system, component, seq, item.frame, item.command, 0, item.autocontinue,
        item.param1, item.param2, item.param3, item.param4, item.x, item.y, item.z, MISSION,
    )


def _item_of(msg) -> MissionItem:
    return MissionItem(
        frame=FRAME_ALIASES.get(msg.frame, msg.frame), command=msg.command,
        param1=msg.param1, param2=msg.param2, param3=msg.param3, param4=msg.param4,
        x=msg.x, y=msg.y, z=msg.z, autocontinue=msg.autocontinue, where=f"vehicle item {msg.seq}",
    )


def _is(kind: str, **fields):
    def test(msg) -> bool:
        return msg.get_type() == kind and all(getattr(msg, k, None) == v for k, v in fields.items())
    return test


def _for(link: MissionLink) -> Callable[[object], bool]:
    # a vehicle answering several clients on one port addresses each answer to its client
    return lambda msg: getattr(msg, "target_system", 0) in (0, link.source_system)


async def upload(link: MissionLink, items: list[MissionItem], on_progress: OnProgress | None = None,
                 timeout_s: float = ITEM_TIMEOUT_S, retries: int = RETRIES) -> None:
    """Send ``items`` (vehicle layout, see :func:`wire_items`) and wait for the vehicle's ACK."""
    system, component = _target(link)
    _for_us = _for(link)
    link.drain()
    last = mavlink2.MAVLink_mission_count_message(system, component, len(items), MISSION)
    sent_upto = -1
    tries = 0
    while True:
        link.send(last)
        msg = await link.recv(
            lambda m: _for_us(m) and (m.get_type() in ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"))
            and getattr(m, "mission_type", MISSION) == MISSION,
            timeout_s,
        )
        if msg is None:
            tries += 1
            if tries > retries:
                stalled = UploadUnconfirmed if sent_upto == len(items) - 1 else MissionTransferError
                raise stalled(
                    f"{link.url}: upload stalled after {sent_upto + 1} of {len(items)} items "
                    f"(no answer in {retries + 1} x {timeout_s:g} s)")
            continue
        tries = 0
        if msg.get_type() == "MISSION_ACK":
            if msg.type != mavlink2.MAV_MISSION_ACCEPTED:
                raise MissionTransferError(f"{link.url}: vehicle refused the mission: {_result_name(msg.type)}",
                                           transient=msg.type == mavlink2.MAV_MISSION_OPERATION_CANCELLED)
            if sent_upto != len(items) - 1:
                raise MissionTransferError(f"{link.url}: vehicle acknowledged after {sent_upto + 1} of {len(items)} items")
            return
        seq = msg.seq
        if not 0 <= seq < len(items):
            raise MissionTransferError(f"{link.url}: vehicle asked for item {seq} of {len(items)}")
        last = _item_msg(link, seq, items[seq])
        if seq > sent_upto:
            sent_upto = seq
            if on_progress is not None:
                on_progress(Progress(seq + 1, len(items)))


async def download(link: MissionLink, timeout_s: float = ITEM_TIMEOUT_S, retries: int = RETRIES) -> list[MissionItem]:
    """The vehicle's mission, in its own layout (ArduPilot: home first)."""
    system, component = _target(link)
    _for_us = _for(link)
    link.drain()

    async def ask(request, test, what: str):
        for _ in range(retries + 1):
            link.send(request)
            msg = await link.recv(lambda m: _for_us(m) and test(m), timeout_s)
            if msg is not None:
                return msg
        raise MissionTransferError(f"{link.url}: download stalled: no {what} in {retries + 1} x {timeout_s:g} s")

    count_msg = await ask(mavlink2.MAVLink_mission_request_list_message(system, component, MISSION),
                          _is("MISSION_COUNT", mission_type=MISSION), "MISSION_COUNT")
    items = []
    for seq in range(count_msg.count):
        msg = await ask(mavlink2.MAVLink_mission_request_int_message(system, component, seq, MISSION),
                        _is("MISSION_ITEM_INT", seq=seq, mission_type=MISSION), f"item {seq}")
        items.append(_item_of(msg))
    link.send(mavlink2.MAVLink_mission_ack_message(system, component, mavlink2.MAV_MISSION_ACCEPTED, MISSION))
    return items


async def clear(link: MissionLink, timeout_s: float = ITEM_TIMEOUT_S, retries: int = RETRIES) -> None:
    """MISSION_CLEAR_ALL, acknowledged."""
    system, component = _target(link)
    _for_us = _for(link)
    link.drain()
    for _ in range(retries + 1):
        link.send(mavlink2.MAVLink_mission_clear_all_message(system, component, MISSION))
        ack = await link.recv(lambda m: _for_us(m) and _is("MISSION_ACK")(m), timeout_s)
        if ack is None:
            continue
        if ack.type != mavlink2.MAV_MISSION_ACCEPTED:
            raise MissionTransferError(f"{link.url}: vehicle refused to clear: {_result_name(ack.type)}")
        return
    raise MissionTransferError(f"{link.url}: no answer to MISSION_CLEAR_ALL")


# ---------------------------------------------------------------------------------------
# layout and comparison


def wire_items(items, home: tuple[float, float, float] | None, ardupilot: bool) -> list[MissionItem]:
    """The items flown (and home, lat, lon, alt AMSL) as the vehicle stores them: ArduPilot
    wants home in slot 0."""
    return ([home_item(home)] if ardupilot else []) + list(items)


def flown_items(wire: list[MissionItem], ardupilot: bool) -> list[MissionItem]:
    """What a vehicle will fly, from a download (ArduPilot's slot 0 is its current home)."""
    return list(wire[1:]) if ardupilot else list(wire)


def _same_float(a: float, b: float) -> bool:
    # the wire carries float32: compare what both ends can represent
    fa, fb = np.float32(a), np.float32(b)
    return bool((math.isnan(fa) and math.isnan(fb)) or fa == fb)


def differences(expected: list[MissionItem], actual: list[MissionItem]) -> list[str]:
    """Human-readable differences between two flown item lists; empty when they are equal."""
    if len(expected) != len(actual):
        return [f"vehicle holds {len(actual)} items, expected {len(expected)}"]
    found = []
    for n, (e, a) in enumerate(zip(expected, actual)):
        exact = [k for k in ("frame", "command", "autocontinue", "x", "y") if getattr(e, k) != getattr(a, k)]
        close = [k for k in ("param1", "param2", "param3", "param4", "z") if not _same_float(getattr(e, k), getattr(a, k))]
        for k in exact + close:
            found.append(f"item {n}: {k} is {getattr(a, k)!r}, expected {getattr(e, k)!r}")
    return found


async def verified_upload(link: MissionLink, wire: list[MissionItem], *,
                          on_progress: OnProgress | None = None,
                          say: Callable[[str], None] | None = None,
                          timeout_s: float = ITEM_TIMEOUT_S) -> None:
    """Upload ``wire`` (vehicle layout), read it back and compare; MissionTransferError if the
    vehicle does not hold exactly what was sent."""
    try:
        await upload(link, wire, on_progress, timeout_s=timeout_s)
    except UploadUnconfirmed:
        if say is not None:
            say(f"{link.url}: no acknowledgement of the last item; reading the mission back to see")
    back = await download(link, timeout_s=timeout_s)
    diff = differences(flown_items(wire, link.is_ardupilot), flown_items(back, link.is_ardupilot))
    if diff:
        raise MissionTransferError(f"{link.url}: read-back differs: " + "; ".join(diff[:3]))


async def download_flown(link: MissionLink, timeout_s: float = ITEM_TIMEOUT_S
                         ) -> tuple[list[MissionItem], tuple[float, float, float] | None]:
    """What the vehicle flies, and its home (ArduPilot's slot 0; None for PX4)."""
    wire = await download(link, timeout_s=timeout_s)
    home = (wire[0].lat_deg, wire[0].lon_deg, wire[0].z) if link.is_ardupilot and wire else None
    return flown_items(wire, link.is_ardupilot), home


async def verified_clear(link: MissionLink, timeout_s: float = ITEM_TIMEOUT_S) -> None:
    """MISSION_CLEAR_ALL, then a download to see that nothing is left."""
    await clear(link, timeout_s=timeout_s)
    left = flown_items(await download(link, timeout_s=timeout_s), link.is_ardupilot)
    if left:
        raise MissionTransferError(f"{link.url}: vehicle still holds {len(left)} item(s) after MISSION_CLEAR_ALL",
                                   transient=False)


MISSION_REPLIES = ("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK", "MISSION_COUNT", "MISSION_ITEM_INT")


class VehicleMissionLink:
    """An agent's :class:`~agent.vehicle.vehicle.Vehicle` as a :class:`MissionLink`: its
    mission answers go to an inbox while the rest of its traffic flows on; ``close()``
    stops that. The vehicle must be connected (its sysid known)."""

    def __init__(self, vehicle) -> None:
        self._vehicle = vehicle
        self.url = vehicle.link.url
        self.sysid = vehicle.sysid
        self.compid = vehicle.compid
        self.source_system = vehicle.link.mav.srcSystem
        self._inbox = Inbox(source=lambda: vehicle.sysid)
        self._removers = [vehicle.link.add_handler(t, self._inbox.put) for t in MISSION_REPLIES]

    @property
    def is_ardupilot(self) -> bool:
        autopilot = self._vehicle.autopilot
        return autopilot is not None and autopilot.mav_autopilot == mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA

    def send(self, msg) -> object:
        return self._vehicle.link.send(msg)

    async def recv(self, test, timeout_s: float):
        return await self._inbox.recv(test, timeout_s)

    def drain(self) -> None:
        self._inbox.drain()

    def close(self) -> None:
        for remove in self._removers:
            remove()
        self._removers = []

    def __enter__(self) -> "VehicleMissionLink":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
