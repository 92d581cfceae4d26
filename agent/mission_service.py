"""The agent's mission service: it carries the MAVLink mission protocol to its own vehicle on
the ground station's behalf.

A ground station cannot reach the vehicles' MAVLink when each agent runs on a companion
computer beside its autopilot; the agent holds that link already. It answers queries on
``swarm/<s>/uav/<id>/mission`` (its own id only): a :class:`~agent.bus.payloads.MissionRequest`
(upload, download, clear) is carried out through the vehicle link with the mission client
the ground station uses too (:mod:`agent.vehicle.mission`), and answered with a
:class:`~agent.bus.payloads.MissionReply` (items verified by reading them back, or why not).

Guards: a request that fails validation is refused with an error reply and counted in the
bus's bad payloads; one operation at a time (another one meanwhile is refused as busy, so a
flood queues nothing beyond MAX_WAITING hand-overs to the loop); each runs as its own
asyncio task, bounded by OP_TIMEOUT_S, beside the control loop, which it never waits for.
"""

from __future__ import annotations

import asyncio
import logging
import math
import threading
from typing import Callable

from agent.bus import keys
from agent.bus.payloads import MissionItemPayload, MissionReply, MissionRequest, PayloadError, decode, encode
from agent.errors import AgentError
from agent.vehicle.mission import (
    MissionItem, MissionTransferError, VehicleMissionLink, download_flown, verified_clear, verified_upload, wire_items,
)

log = logging.getLogger(__name__)

#: Wall seconds one operation may take (a 1000-item upload over a slow telemetry radio fits).
OP_TIMEOUT_S = 60.0
#: Requests handed to the loop and not yet taken: beyond this a flood is answered busy at once.
MAX_WAITING = 8


def items_to_payload(items) -> tuple[MissionItemPayload, ...]:
    """Mission items as the bus carries them (NaN parameters as None)."""
    def param(v: float) -> float | None:
        return None if math.isnan(v) else float(v)

    return tuple(MissionItemPayload(frame=it.frame, command=it.command, param1=param(it.param1),
                                    param2=param(it.param2), param3=param(it.param3), param4=param(it.param4),
                                    x=it.x, y=it.y, z=it.z, autocontinue=it.autocontinue) for it in items)


def items_from_payload(items: tuple[MissionItemPayload, ...]) -> list[MissionItem]:
    def param(v: float | None) -> float:
        return math.nan if v is None else v

    return [MissionItem(frame=it.frame, command=it.command, param1=param(it.param1), param2=param(it.param2),
                        param3=param(it.param3), param4=param(it.param4), x=it.x, y=it.y, z=it.z,
                        autocontinue=it.autocontinue, where=f"item {n}") for n, it in enumerate(items)]


class MissionService:
    """Answers mission queries for UAV ``uav_id`` with the vehicle ``vehicle()`` gives (None:
    not connected yet)."""

    def __init__(self, uav_id: int, bus, vehicle: Callable[[], object], loop: asyncio.AbstractEventLoop) -> None:
        self.uav_id = uav_id
        self.key = keys.mission_key(bus.swarm, uav_id)
        self._bus = bus
        self._vehicle = vehicle
        self._loop = loop
        self._busy = False
        self._waiting = 0  # handed to the loop, not yet begun (guarded by _lock)
        self._lock = threading.Lock()
        self._tasks: set[asyncio.Task] = set()
        self._queryable = None
        self.served = 0
        self.refused = 0

    def start(self) -> None:
        self._queryable = self._bus.serve_queries(self.key, self._on_query)

    def stop(self) -> None:
        """Answer no more (the UAV leaves a session that stays open); operations running are
        cancelled."""
        self._bus.undeclare(self._queryable)
        for task in list(self._tasks):
            task.cancel()

    # --- on a Zenoh thread --------------------------------------------------------------

    def _on_query(self, query) -> None:
        try:
            if query.payload is None:
                raise PayloadError("a mission query carries a MissionRequest")
            request = decode(self.key, query.payload, MissionRequest)
        except PayloadError as exc:
            self.refused += 1
            self._bus.count_bad(self.key, exc)
            _answer(query, self.key, None, f"refused: {exc}")
            return
        with self._lock:
            full = self._waiting >= MAX_WAITING
            if not full:
                self._waiting += 1
        if full:
            _answer(query, self.key, self._failed(request, "busy: another mission operation is running", True))
            return
        try:
            self._loop.call_soon_threadsafe(self._begin, query, request)
        except RuntimeError:  # the agent's loop has closed: it is leaving
            _answer(query, self.key, None, "the agent is stopping")

    # --- on the agent's loop --------------------------------------------------------------

    def _begin(self, query, request: MissionRequest) -> None:
        with self._lock:
            self._waiting -= 1
        if self._busy:
            _answer(query, self.key, self._failed(request, "busy: another mission operation is running", True))
            return
        self._busy = True
        task = self._loop.create_task(self._serve(query, request), name=f"mission {request.op}")
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)

    async def _serve(self, query, request: MissionRequest) -> None:
        try:
            log.info("UAV %d: mission %s for %s%s", self.uav_id, request.op, request.sender,
                     f" ({len(request.items)} items)" if request.items else "")
            reply = await asyncio.wait_for(self._carry(request), OP_TIMEOUT_S)
            self.served += 1
        except asyncio.TimeoutError:
            reply = self._failed(request, f"the vehicle did not finish the {request.op} in {OP_TIMEOUT_S:g} s", True)
        except (AgentError, ValueError) as exc:
            reply = self._failed(request, str(exc), getattr(exc, "transient", False))
        except Exception as exc:  # a bug here must cost one answer, never the agent
            log.exception("mission %s failed on UAV %d", request.op, self.uav_id)
            reply = self._failed(request, f"{type(exc).__name__}: {exc}", False)
        finally:
            self._busy = False
        if not reply.ok:
            log.warning("UAV %d: mission %s failed: %s", self.uav_id, request.op, reply.error)
        _answer(query, self.key, reply)

    def _failed(self, request: MissionRequest, error: str, transient: bool) -> MissionReply:
        return MissionReply(id=self.uav_id, op=request.op, ok=False, error=error[:256], transient=transient)

    async def _carry(self, request: MissionRequest) -> MissionReply:
        vehicle = self._vehicle()
        if vehicle is None or not vehicle.state.link_alive:
            raise MissionTransferError("its vehicle is not connected to the agent")
        with VehicleMissionLink(vehicle) as link:
            ardupilot = link.is_ardupilot
            if request.op == "upload":
                items = items_from_payload(request.items)
                await verified_upload(link, wire_items(items, request.home, ardupilot))
                return MissionReply(id=self.uav_id, op="upload", ok=True, verified=True, count=len(items))
            if request.op == "clear":
                await verified_clear(link)
                return MissionReply(id=self.uav_id, op="clear", ok=True, verified=True, count=0)
            flown, home = await download_flown(link)
            return MissionReply(id=self.uav_id, op="download", ok=True, count=len(flown),
                                items=items_to_payload(flown), home=home)


def _answer(query, key: str, reply: MissionReply | None, error: str = "") -> None:
    """Reply (an error reply without ``reply``) and end the query for its asker."""
    try:
        if reply is not None:
            query.reply(key, encode(reply))
        else:
            query.reply_err(error[:256].encode())
    except Exception as exc:  # the asker gave up, or the session is closing
        log.debug("mission reply on %s not sent: %s", key, exc)
    finally:
        query.drop()
