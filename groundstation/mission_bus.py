"""Missions through the swarm: the ground station asks each UAV's agent to carry them.

Each agent answers queries on ``swarm/<s>/uav/<id>/mission`` (agent.mission_service) with its
own vehicle link, so the ground station needs nothing but the bus: no vehicle address, no
MAVLink route to a companion computer. :class:`AgentTarget` is a
``groundstation.mission_upload.MissionTarget``, so an upload through the agents has the same
all-or-nothing guarantee as one over direct links.
"""

from __future__ import annotations

import asyncio

import zenoh

from agent.bus import keys
from agent.bus.payloads import MAX_MISSION_ITEMS, MissionReply, MissionRequest, PayloadError, decode, encode
from agent.bus.session import SwarmBus
from agent.mission_service import OP_TIMEOUT_S, items_from_payload, items_to_payload
from agent.vehicle.mission import MissionItem, MissionTransferError

#: How long the ground station waits for an agent's answer: the agent's own bound, and a
#: margin for the bus.
ASK_TIMEOUT_S = OP_TIMEOUT_S + 10.0

Home = tuple[float, float, float] | None


async def ask(bus: SwarmBus, request: MissionRequest, timeout_s: float = ASK_TIMEOUT_S) -> MissionReply:
    """Send ``request`` to its UAV's agent and return the reply; MissionTransferError when no
    agent answers, the answer is an error or it cannot be read. A reply that says the
    operation failed is returned (``ok`` false) for the caller to judge."""
    key = keys.mission_key(bus.swarm, request.id)
    loop = asyncio.get_running_loop()
    finished = loop.create_future()
    replies: list = []

    def on_reply(reply) -> None:  # Zenoh thread
        replies.append(reply)

    def on_end() -> None:  # Zenoh thread: every queryable answered, or the timeout
        loop.call_soon_threadsafe(lambda: finished.done() or finished.set_result(None))

    bus.session.get(key, zenoh.handlers.Callback(on_reply, on_end), payload=encode(request), timeout=timeout_s)
    await finished
    who = f"UAV {request.id}'s agent"
    if not replies:
        raise MissionTransferError(f"{who} did not answer on {key} within {timeout_s:g} s")
    reply = replies[0]
    if reply.ok is None:
        raise MissionTransferError(f"{who}: {reply.err.payload.to_bytes().decode(errors='replace')}",
                                   transient=False)
    try:
        answer = decode(key, reply.ok.payload, MissionReply)
    except PayloadError as exc:
        raise MissionTransferError(f"{who} answered with a bad reply: {exc}", transient=False) from None
    if answer.op != request.op:
        raise MissionTransferError(f"{who} answered a {answer.op}, not the {request.op} asked", transient=False)
    return answer


async def carried(bus: SwarmBus, request: MissionRequest, timeout_s: float = ASK_TIMEOUT_S) -> MissionReply:
    """:func:`ask`, with a reply that says the operation failed raised as MissionTransferError."""
    answer = await ask(bus, request, timeout_s)
    if not answer.ok:
        raise MissionTransferError(f"UAV {request.id}: {answer.error}", transient=answer.transient)
    return answer


def upload_request(uav_id: int, items: list[MissionItem], home: Home) -> MissionRequest:
    if len(items) > MAX_MISSION_ITEMS:
        raise MissionTransferError(f"{len(items)} items: the bus carries missions of up to {MAX_MISSION_ITEMS} "
                                   "(give --vehicles to upload over MAVLink directly)", transient=False)
    return MissionRequest(id=uav_id, op="upload", items=items_to_payload(items), home=home)


class AgentTarget:
    """UAV ``uav_id``'s vehicle, reached through its agent (a MissionTarget)."""

    def __init__(self, bus: SwarmBus, uav_id: int, timeout_s: float = ASK_TIMEOUT_S) -> None:
        self._bus = bus
        self.sysid = uav_id
        self.label = f"through agent {uav_id}"
        self._timeout_s = timeout_s

    async def connect(self, timeout_s: float) -> None:
        """Nothing to open: the agent holds the vehicle link (the download says if it answers)."""

    async def download(self) -> tuple[list[MissionItem], Home]:
        answer = await carried(self._bus, MissionRequest(id=self.sysid, op="download"), self._timeout_s)
        return items_from_payload(answer.items), answer.home

    async def upload(self, items: list[MissionItem], home: Home, say) -> None:
        await carried(self._bus, upload_request(self.sysid, items, home), self._timeout_s)

    async def close(self) -> None:
        pass

    def hint(self) -> str:
        return ""
