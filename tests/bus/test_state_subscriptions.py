"""States by neighbour id (``SwarmBus.on_states(callback, ids=...)``) over real Zenoh sessions
through a real router: an agent receives only the UAVs it subscribed to, while a ground
station subscribed to all receives every one; the set changes without losing a state of a
UAV kept in it.

Each UAV publishes from a session of its own, as agents do. The router forwards a session
only what it subscribed to, so absence is a routing fact, not a timing one; each check still
waits until the ground station, which hears everyone, has seen the round in question.
"""

from __future__ import annotations

import threading
import time

import pytest

from agent.bus import keys
from agent.bus import payloads as p
from agent.bus.session import SwarmBus

pytestmark = pytest.mark.timeout(120)

S = "near"
N = 5
TIMEOUT_S = 30.0


def _state(uav_id: int, seq: int) -> p.UavState:
    return p.UavState(id=uav_id, seq=seq, stamp_s=time.time(), pos_ned_m=[seq, uav_id, -10],
                      vel_ned_mps=[0, 0, 0], mode="formation")


class Seen:
    """(id, seq) of every state a callback got, waitable."""

    def __init__(self) -> None:
        self.cond = threading.Condition()
        self.got: list[tuple[int, int]] = []

    def __call__(self, state: p.UavState, _recv_s: float) -> None:
        with self.cond:
            self.got.append((state.id, state.seq))
            self.cond.notify_all()

    def ids(self) -> set[int]:
        with self.cond:
            return {i for i, _ in self.got}

    def seqs(self, uav_id: int) -> list[int]:
        with self.cond:
            return [s for i, s in self.got if i == uav_id]

    def wait(self, predicate, timeout_s: float = TIMEOUT_S) -> bool:
        with self.cond:
            return self.cond.wait_for(lambda: predicate(self), timeout_s)


@pytest.fixture
def uavs(router):
    """A publishing bus per UAV 1..N and a ground-station bus; closed after the test."""
    buses = {i: SwarmBus(router, S).open() for i in range(1, N + 1)}
    gs = SwarmBus(router, S).open()
    try:
        yield buses, gs
    finally:
        for bus in (*buses.values(), gs):
            bus.close()


def _round(buses: dict[int, SwarmBus], seq: int) -> None:
    for uav_id, bus in buses.items():
        bus.publish(_state(uav_id, seq))


def _rounds_until(buses, predicate, start: int = 0) -> int:
    """Publish rounds (seq start, start+1, ...) until ``predicate(seq)``; the last seq sent.
    A fresh subscription takes a moment to reach the router: rounds before it are not heard."""
    deadline = time.monotonic() + TIMEOUT_S
    seq = start
    while True:
        _round(buses, seq)
        if predicate(seq):
            return seq
        assert time.monotonic() < deadline, "the states did not arrive"
        seq += 1


def test_an_agent_hears_only_its_neighbours_while_the_ground_station_hears_all(uavs):
    buses, gs = uavs
    everyone, near = Seen(), Seen()
    gs.on_states(everyone)
    subscription = buses[1].on_states(near, ids={2, 3})
    assert subscription.ids == {2, 3}
    seq = _rounds_until(buses, lambda k: near.wait(lambda s: {2, 3} <= s.ids(), 0.05))
    last = _rounds_until(buses, lambda k: everyone.wait(
        lambda s: all(k in s.seqs(i) for i in range(1, N + 1)), 0.05) and near.wait(
        lambda s: all(k in s.seqs(i) for i in (2, 3)), 0.05), start=seq + 1)
    assert near.ids() == {2, 3}  # not 1 (itself), 4 or 5
    assert everyone.ids() == set(range(1, N + 1))
    # a neighbour's states come in order, none lost on the way
    for uav_id in (2, 3):
        got = near.seqs(uav_id)
        assert got == list(range(got[0], last + 1))
    assert buses[1].counters.received == len(near.got)


def test_a_changed_neighbour_set_is_heard_from_the_next_state_on(uavs):
    buses, gs = uavs
    near = Seen()
    subscription = buses[1].on_states(near, ids=[2, 3])
    seq = _rounds_until(buses, lambda k: near.wait(lambda s: {2, 3} <= s.ids(), 0.05))
    subscription.set_ids({3, 4})
    assert subscription.ids == {3, 4}
    changed = seq + 1
    last = _rounds_until(buses, lambda k: near.wait(lambda s: 4 in s.ids(), 0.05), start=changed)
    last = _rounds_until(buses, lambda k: near.wait(
        lambda s: all(k in s.seqs(i) for i in (3, 4)), 0.05), start=last + 1)
    # UAV 3 stayed in the set: not one of its states was missed across the change
    threes = near.seqs(3)
    assert threes == list(range(threes[0], last + 1))
    # UAV 2 left it: by the time 3 and 4 were heard in a round, 2 was no longer sent
    assert max(near.seqs(2)) < last, near.seqs(2)
    assert 5 not in near.ids()


def test_all_again_none_and_bad_ids(uavs):
    buses, gs = uavs
    seen = Seen()
    subscription = buses[1].on_states(seen, ids=())
    assert subscription.ids == frozenset()
    with pytest.raises(keys.BusKeyError, match="255"):
        subscription.set_ids({2, 255})
    assert subscription.ids == frozenset()  # a bad id changes nothing
    subscription.subscribe_all()
    assert subscription.ids is None
    _rounds_until(buses, lambda k: seen.wait(lambda s: s.ids() == set(range(1, N + 1)), 0.05))
    subscription.close()
    assert subscription.ids == frozenset()
    with pytest.raises(keys.BusKeyError):
        buses[1].on_states(seen, ids=[0])


def test_on_a_loop_as_an_agent_uses_it(router, uavs):
    # an agent's bus hands samples to its asyncio loop; it changes the set from the loop
    import asyncio

    buses, _gs = uavs

    async def main() -> tuple[set[int], set[int], bool]:
        loop = asyncio.get_running_loop()
        got: asyncio.Queue = asyncio.Queue()
        with SwarmBus(router, S, loop=loop) as agent:
            on_loop = []

            def callback(state: p.UavState, _recv_s: float) -> None:
                on_loop.append(asyncio.get_running_loop() is loop)
                got.put_nowait(state.id)

            subscription = agent.on_states(callback, ids={4})

            async def heard(wanted: int) -> set[int]:
                seen: set[int] = set()
                for seq in range(400):
                    _round(buses, seq)
                    try:
                        while True:
                            seen.add(await asyncio.wait_for(got.get(), 0.05))
                    except asyncio.TimeoutError:
                        pass
                    if wanted in seen:
                        return seen
                raise AssertionError(f"UAV {wanted}'s states did not arrive")

            first = await heard(4)
            subscription.set_ids({5})
            while not got.empty():
                got.get_nowait()
            second = await heard(5)
            return first, second, all(on_loop)

    first, second, on_loop = asyncio.run(main())
    assert first == {4} and on_loop
    assert 5 in second and second <= {4, 5}  # a 4 still on its way when the set changed
