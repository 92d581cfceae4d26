"""Presence: which agents are on the bus, from their liveliness tokens.

An agent holds a token on ``swarm/<s>/uav/<id>`` while its session lives. Zenoh drops it the
moment the session closes or the process dies (a SIGKILLed agent disappears in a few ms; a
frozen one only after the transport lease, about 10 s by default). The watcher turns token
appearances and disappearances into join/leave events with the UAV id.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

import zenoh

from agent.bus import keys

PresenceCallback = Callable[[int], None]


class PresenceWatcher:
    """Members of one swarm (UAV ids with a live token), with join/leave callbacks.

    Built by ``SwarmBus.watch_presence``. Tokens that exist already are reported as joins at
    declaration. Ids must be unique on a bus: Zenoh (1.10) merges tokens with the same key,
    so with two holders of one id, whether the first one leaving reports a leave is not
    defined (measured both ways).
    """

    def __init__(
        self,
        session: zenoh.Session,
        swarm: str,
        deliver: Callable[[Callable[..., None], Any], None],
        on_join: PresenceCallback | None = None,
        on_leave: PresenceCallback | None = None,
    ) -> None:
        self._members: set[int] = set()
        self._cond = threading.Condition()
        self._deliver = deliver
        self._on_join = on_join
        self._on_leave = on_leave
        self.bad_keys = 0
        self._sub = session.liveliness().declare_subscriber(
            keys.all_presence(swarm), self._on_sample, history=True
        )

    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            parsed = keys.parse_key(str(sample.key_expr))
        except keys.BusKeyError:
            parsed = None
        if parsed is None or parsed.topic != "presence" or parsed.uav_id is None:
            self.bad_keys += 1
            return
        uav_id = parsed.uav_id
        joined = sample.kind == zenoh.SampleKind.PUT
        with self._cond:
            changed = (uav_id not in self._members) if joined else (uav_id in self._members)
            if joined:
                self._members.add(uav_id)
            else:
                self._members.discard(uav_id)
            self._cond.notify_all()
        event = self._on_join if joined else self._on_leave
        if changed and event is not None:
            self._deliver(event, uav_id)

    def members(self) -> frozenset[int]:
        with self._cond:
            return frozenset(self._members)

    def wait_for(self, predicate: Callable[[frozenset[int]], bool], timeout_s: float) -> bool:
        """Block until ``predicate(members)`` holds; False on timeout."""
        with self._cond:
            return self._cond.wait_for(lambda: predicate(frozenset(self._members)), timeout_s)

    def wait_present(self, ids: set[int] | frozenset[int], timeout_s: float) -> bool:
        return self.wait_for(lambda m: set(ids) <= m, timeout_s)

    def wait_absent(self, ids: set[int] | frozenset[int], timeout_s: float) -> bool:
        return self.wait_for(lambda m: not (set(ids) & m), timeout_s)

    def close(self) -> None:
        self._sub.undeclare()
