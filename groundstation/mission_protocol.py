"""The MAVLink mission protocol, client side, on one :class:`VehicleLink`.

Upload: MISSION_COUNT -> (MISSION_REQUEST_INT n -> MISSION_ITEM_INT n)* -> MISSION_ACK.
Download: MISSION_REQUEST_LIST -> MISSION_COUNT -> (MISSION_REQUEST_INT n -> MISSION_ITEM_INT n)*
-> our MISSION_ACK. Clear: MISSION_CLEAR_ALL -> MISSION_ACK.
As the protocol says, the client re-sends its last message when the answer does not come
within a timeout (1.5 s, 5 retries by default) and answers a repeated request again.

Layout on the vehicle: ArduPilot keeps home as item 0 (whatever is uploaded there, a download
gives its current home back); PX4 holds only the items. :func:`wire_items` and
:func:`flown_items` convert between a :class:`~groundstation.missions.Mission` and that layout.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from groundstation.errors import GroundStationError
from groundstation.missions import FRAME_ALIASES, Mission, MissionItem, home_item
from groundstation.vehicle_link import VehicleLink

ITEM_TIMEOUT_S = 1.5
RETRIES = 5
MISSION = mavlink2.MAV_MISSION_TYPE_MISSION


class MissionTransferError(GroundStationError):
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


def _target(link: VehicleLink) -> tuple[int, int]:
    if link.sysid is None:
        raise MissionTransferError(f"{link.url}: not connected (no heartbeat seen yet)")
    return link.sysid, link.compid or 1


def _item_msg(link: VehicleLink, seq: int, item: MissionItem):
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


def _for_us(msg) -> bool:
    # a vehicle answering several clients on one port addresses each answer to its client
    return getattr(msg, "target_system", 255) in (0, 255)


async def upload(link: VehicleLink, items: list[MissionItem], on_progress: OnProgress | None = None,
                 timeout_s: float = ITEM_TIMEOUT_S, retries: int = RETRIES) -> None:
    """Send ``items`` (vehicle layout, see :func:`wire_items`) and wait for the vehicle's ACK."""
    system, component = _target(link)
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


async def download(link: VehicleLink, timeout_s: float = ITEM_TIMEOUT_S, retries: int = RETRIES) -> list[MissionItem]:
    """The vehicle's mission, in its own layout (ArduPilot: home first)."""
    system, component = _target(link)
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


async def clear(link: VehicleLink, timeout_s: float = ITEM_TIMEOUT_S, retries: int = RETRIES) -> None:
    """MISSION_CLEAR_ALL, acknowledged."""
    system, component = _target(link)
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


def wire_items(mission: Mission, ardupilot: bool) -> list[MissionItem]:
    """The items as the vehicle stores them: ArduPilot wants home in slot 0."""
    return ([home_item(mission.home)] if ardupilot else []) + list(mission.items)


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
