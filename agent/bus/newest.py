"""NewestStates: the newest UavState of each UAV, decoded when read rather than on arrival.

A reader that looks at the swarm now and then (a status table once a second) needs each UAV's
newest state when it looks, not every state the agents publish in between: ten a second per
UAV at 10 Hz control, each decoded and validated at the cost of a control step's tenth. This
keeps each key's newest bytes as the sample arrives (a dict assignment on Zenoh's thread) and
decodes them when :meth:`NewestStates.read` is called: a reader once a second decodes each
state it shows once. A payload that fails validation is counted in the bus's counters when it
is read; one replaced by a newer sample before any read is never looked at (nor shown).

    newest = bus.newest_states()
    newest.wait_for(lambda states: len(states) >= n, timeout_s=60)
    states = newest.read()          # {uav id: UavState}
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import zenoh

from agent.bus import keys
from agent.bus.payloads import PayloadError, UavState, decode

if TYPE_CHECKING:
    from agent.bus.session import SwarmBus


class NewestStates:
    """Every UAV's newest state on ``bus``'s swarm, from the moment it is made."""

    def __init__(self, bus: SwarmBus) -> None:
        self._bus = bus
        self._arrived = threading.Condition()
        self._raw: dict[str, bytes] = {}  # key -> newest bytes not yet read
        self._states: dict[int, UavState] = {}  # read so far (only read() touches it)
        self._read_lock = threading.Lock()
        self.arrived = 0  # samples come in so far, read or not
        self.subscriber = bus.session.declare_subscriber(keys.all_states(bus.swarm), self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE:
            return  # a state is never withdrawn; its UAV just stops publishing
        data = sample.payload.to_bytes()
        with self._arrived:
            self._raw[str(sample.key_expr)] = data
            self.arrived += 1
            self._arrived.notify_all()

    def read(self) -> dict[int, UavState]:
        """Each UAV's newest valid state so far, by id."""
        with self._read_lock:
            with self._arrived:
                fresh, self._raw = self._raw, {}
            for key, data in fresh.items():
                try:
                    state = decode(key, data)
                except PayloadError as exc:
                    self._bus.count_bad(key, exc)
                    continue
                self._bus.count_received()
                self._states[state.id] = state
            return dict(self._states)

    def unread(self) -> frozenset[str]:
        """The keys a sample has come in on since the last read."""
        with self._arrived:
            return frozenset(self._raw)

    def wait_for(self, predicate: Callable[[dict[int, UavState]], bool], timeout_s: float) -> bool:
        """Wait until ``predicate(read())`` holds, reading again as states arrive; False
        once ``timeout_s`` has passed without it."""
        deadline = time.monotonic() + timeout_s
        while not predicate(self.read()):
            with self._arrived:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    return False
                if not self._raw:
                    self._arrived.wait(remaining)
        return True
