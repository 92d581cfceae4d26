"""The MAVLink mission protocol of one vehicle: upload, download, clear.

Upload: MISSION_COUNT -> MISSION_REQUEST_INT(seq) ... -> MISSION_ITEM(_INT) ... ->
MISSION_ACK. Items are collected aside and replace the stored list only when the last one has
arrived, so an upload that breaks off (timeout, refused item, a new COUNT) leaves the old
mission intact. Requests are repeated when an item does not come (wall clock, as the link
is real), and the upload is cancelled after a few tries.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from simvehicle import mission as mi

M = mavlink2
REQUEST_RETRY_S = 1.0
REQUEST_TRIES = 5

Peer = tuple[int, int]


@dataclass
class _Upload:
    peer: Peer
    mission_type: int
    count: int
    items: list[mi.MissionItem] = field(default_factory=list)
    last_heard_s: float = 0.0
    tries: int = 1


class MissionProtocol:
    """Serves one vehicle's :class:`~simvehicle.mission.MissionStore` over MAVLink.

    ``home_item`` gives the item that ArduPilot reports as seq 0 of the mission (its home),
    or None for PX4; ``replaced(mission_type)`` is called after a list changed; and
    ``may_clear()`` tells whether the mission may be cleared now (not while flying it).
    """

    def __init__(self, mav, store: mi.MissionStore, home_item: Callable[[], mi.MissionItem | None],
                 replaced: Callable[[int], None], may_clear: Callable[[], bool]) -> None:
        self.mav = mav
        self.store = store
        self.home_item = home_item
        self.replaced = replaced
        self.may_clear = may_clear
        self.upload: _Upload | None = None

    # ------------------------------------------------------------------ upload
    def on_count(self, msg, peer: Peer, now_s: float) -> None:
        mtype = int(getattr(msg, "mission_type", 0))
        if mtype not in mi.MISSION_TYPES:
            self._ack(peer, M.MAV_MISSION_UNSUPPORTED, mtype)
            return
        if self.upload is not None and self.upload.peer != peer:
            self._ack(peer, M.MAV_MISSION_DENIED, mtype)  # someone else is uploading
            return
        self.upload = None
        count = int(msg.count)
        if count == 0:
            self.store.clear(mtype)
            self.replaced(mtype)
            self._ack(peer, M.MAV_MISSION_ACCEPTED, mtype)
            return
        if count > mi.MAX_ITEMS:
            self._ack(peer, M.MAV_MISSION_NO_SPACE, mtype)
            return
        self.upload = _Upload(peer, mtype, count, last_heard_s=now_s)
        self._request_next()

    def on_item(self, item: mi.MissionItem, peer: Peer, now_s: float) -> None:
        up = self.upload
        if up is None or up.peer != peer or item.mission_type != up.mission_type:
            return  # a stray or duplicate item after the upload ended: real firmware ignores it
        expected = len(up.items)
        if item.seq != expected:
            self._request_next()  # out of order: ask again for the one we need
            return
        result = mi.validate(item)
        if result != M.MAV_MISSION_ACCEPTED:
            self.upload = None
            self._ack(peer, result, up.mission_type)
            return
        up.items.append(item)
        up.last_heard_s = now_s
        up.tries = 1
        if len(up.items) < up.count:
            self._request_next()
            return
        self.upload = None
        self.store.replace(up.mission_type, up.items)
        self.replaced(up.mission_type)
        self._ack(peer, M.MAV_MISSION_ACCEPTED, up.mission_type)

    def tick(self, now_s: float) -> None:
        up = self.upload
        if up is None or now_s - up.last_heard_s < REQUEST_RETRY_S * up.tries:
            return
        if up.tries >= REQUEST_TRIES:
            self.upload = None
            self._ack(up.peer, M.MAV_MISSION_OPERATION_CANCELLED, up.mission_type)
            return
        up.tries += 1
        self._request_next()

    def _request_next(self) -> None:
        up = self.upload
        self.mav.mission_request_int_send(up.peer[0], up.peer[1], len(up.items), up.mission_type)

    # ------------------------------------------------------------------ download
    def _items(self, mission_type: int) -> tuple[mi.MissionItem, ...]:
        items = self.store.items(mission_type)
        if mission_type == M.MAV_MISSION_TYPE_MISSION:
            home = self.home_item()
            if home is not None:
                # ArduPilot's item 0 is always its home, whatever was uploaded there.
                items = (home,) + items[1:]
        return items

    def on_request_list(self, msg, peer: Peer) -> None:
        mtype = int(getattr(msg, "mission_type", 0))
        if mtype not in mi.MISSION_TYPES:
            self._ack(peer, M.MAV_MISSION_UNSUPPORTED, mtype)
            return
        self.mav.mission_count_send(peer[0], peer[1], len(self._items(mtype)), mtype)

    def on_request(self, msg, peer: Peer, as_int: bool) -> None:
        mtype = int(getattr(msg, "mission_type", 0))
        items = self._items(mtype) if mtype in mi.MISSION_TYPES else ()
        seq = int(msg.seq)
        if not 0 <= seq < len(items):
            self._ack(peer, M.MAV_MISSION_INVALID_SEQUENCE, mtype)
            return
        it = items[seq]
        if as_int:
            self.mav.mission_item_int_send(peer[0], peer[1], seq, it.frame, it.command, it.current,
                                           it.autocontinue, it.param1, it.param2, it.param3,
                                           it.param4, it.x, it.y, it.z, mtype)
        else:
            x, y = mi.float_xy(it)
            self.mav.mission_item_send(peer[0], peer[1], seq, it.frame, it.command, it.current,
                                       it.autocontinue, it.param1, it.param2, it.param3,
                                       it.param4, x, y, it.z, mtype)

    # ------------------------------------------------------------------ clear
    def on_clear_all(self, msg, peer: Peer) -> None:
        mtype = int(getattr(msg, "mission_type", 0))
        if mtype not in mi.MISSION_TYPES and mtype != M.MAV_MISSION_TYPE_ALL:
            self._ack(peer, M.MAV_MISSION_UNSUPPORTED, mtype)
            return
        if mtype in (M.MAV_MISSION_TYPE_MISSION, M.MAV_MISSION_TYPE_ALL) and not self.may_clear():
            self._ack(peer, M.MAV_MISSION_ERROR, mtype)
            return
        self.store.clear(mtype)
        for t in (mi.MISSION_TYPES if mtype == M.MAV_MISSION_TYPE_ALL else (mtype,)):
            self.replaced(t)
        self._ack(peer, M.MAV_MISSION_ACCEPTED, mtype)

    def _ack(self, peer: Peer, result: int, mission_type: int) -> None:
        self.mav.mission_ack_send(peer[0], peer[1], result, mission_type)
