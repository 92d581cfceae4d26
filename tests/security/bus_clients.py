"""Real swarm-bus clients for the security tests: payload makers and a collector to wait on."""

from __future__ import annotations

import threading
import time
from typing import Any, Callable

import zenoh

from agent.bus.payloads import FormationSetting, IntruderTrack, Payload, UavState, UavStats, encode, key_for
from agent.bus.session import SwarmBus


def forge(rogue: SwarmBus, obj: Payload) -> None:
    """Put `obj` on its key with a plain session put, as an attacker would: a declared
    publisher sends nothing until it hears of a subscriber, which would hide the router's part.
    Blocking congestion control: on a loaded machine the default (drop) may lose a put, and
    the tests must know that what is missing was refused, not dropped on the way."""
    rogue.session.put(key_for(rogue.swarm, obj), encode(obj),
                      congestion_control=zenoh.CongestionControl.BLOCK)


def state(uav_id: int, seq: int, north_m: float = 0.0) -> UavState:
    return UavState(id=uav_id, seq=seq, stamp_s=time.time(), pos_ned_m=(north_m, 0.0, -10.0),
                    vel_ned_mps=(0.0, 0.0, 0.0), mode="formation")


def stats(uav_id: int, steps: int = 0) -> UavStats:
    return UavStats(id=uav_id, stamp_s=time.time(), period_s=0.2, steps=steps)


def formation(shape: str, revision: int) -> FormationSetting:
    return FormationSetting(offsets_ned_m=((0.0, 0.0), (-5.0, -5.0), (-5.0, 5.0)), shape=shape,
                            revision=revision)


def intruder(name: str, north_m: float) -> IntruderTrack:
    return IntruderTrack(name=name, pos_ned_m=(north_m, 0.0, -10.0), vel_ned_mps=(0.0, 0.0, 0.0),
                         radius_m=1.0, stamp_s=time.time())


class Collector:
    """A bus callback that keeps what it is given (the first argument) and can be waited on."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._items: list[Any] = []

    def __call__(self, item: Any, *_rest: Any) -> None:
        with self._cond:
            self._items.append(item)
            self._cond.notify_all()

    @property
    def items(self) -> list[Any]:
        with self._cond:
            return list(self._items)

    def wait_for(self, predicate: Callable[[list[Any]], bool], timeout_s: float = 10.0) -> bool:
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while not predicate(self._items):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
            return True

    def repeat_until(self, send: Callable[[], None], predicate: Callable[[list[Any]], bool],
                     timeout_s: float = 15.0) -> None:
        """Repeat `send` until `predicate` holds: declarations take a moment to reach the router."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            send()
            if self.wait_for(predicate, timeout_s=0.1):
                return
        raise AssertionError(f"nothing expected arrived within {timeout_s} s")


class Witness(Collector):
    """Everything the router lets through on a swarm, in the order it does: one plain subscriber
    on the ground station's session (the only subject that may read all of it), collecting
    (key, kind, payload bytes). Separate subscribers' callbacks may run out of order with each
    other; one subscriber's do not, so a forgery absent from here when a later message from the
    same sender has arrived was refused by the router."""

    def __init__(self, gs: SwarmBus) -> None:
        super().__init__()
        self._subscriber = gs.session.declare_subscriber(
            f"swarm/{gs.swarm}/**",
            lambda s: self((str(s.key_expr), str(s.kind).rsplit(".", 1)[-1], s.payload.to_bytes())))

    def saw(self, obj: Payload, swarm: str) -> bool:
        return (key_for(swarm, obj), "PUT", encode(obj)) in self.items

    def wait_saw(self, obj: Payload, swarm: str, timeout_s: float = 10.0) -> bool:
        entry = (key_for(swarm, obj), "PUT", encode(obj))
        return self.wait_for(lambda got: entry in got, timeout_s)
