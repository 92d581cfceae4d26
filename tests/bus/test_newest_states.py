"""NewestStates (``SwarmBus.newest_states()``) over real Zenoh sessions through a real router:
each UAV's newest state, decoded when read, never a state that a newer one replaced before
the read; bad payloads counted as the bus counts them; waits that end on arrival or timeout.

What has come in is known without reading from ``unread()``: each test's samples come from
one session, which the router hands to the one subscriber in the order they were put, so
once the last one's key is unread every earlier one has arrived.
"""

from __future__ import annotations

import threading
import time

import pytest
import zenoh

from agent.bus import keys
from agent.bus import payloads as p
from agent.bus.session import SwarmBus
from agent.bus.zconfig import client_config
from tests.launcher.proctools import wait_until

pytestmark = pytest.mark.timeout(120)

S = "newest"
TIMEOUT_S = 30.0
PROBE, LAST = 9, 8  # a state that shows the route is up; the last one a test puts


def _state(uav_id: int, seq: int) -> p.UavState:
    return p.UavState(id=uav_id, seq=seq, stamp_s=time.time(), pos_ned_m=[seq, uav_id, -10],
                      vel_ned_mps=[0, 0, 0], mode="formation")


@pytest.fixture
def buses(router):
    with SwarmBus(router, S) as reader, SwarmBus(router, S) as sender:
        yield reader, sender


def _routed(newest, put) -> int:
    """Put probe states until one is read: a new session's first puts can go before the
    reader's subscription has reached it (declarations take a moment to spread). Returns how
    many more than one were put (a late one may still come)."""
    deadline, more = time.monotonic() + TIMEOUT_S, 0
    while not newest.wait_for(lambda states: PROBE in states, 2.0):
        assert time.monotonic() < deadline, "no probe state came through"
        put(_state(PROBE, 0))
        more += 1
    return more


def _all_in(newest) -> None:
    assert wait_until(lambda: keys.state_key(S, LAST) in newest.unread(), TIMEOUT_S), "the last state never came"


def test_a_read_decodes_each_uavs_newest_state_once(buses):
    reader, sender = buses
    newest = reader.newest_states()
    sender.publish(_state(PROBE, 0))
    late_probes = _routed(newest, sender.publish)
    newest.read()
    before = reader.counters.received
    for seq in range(1, 21):
        for uav_id in (1, 2):
            sender.publish(_state(uav_id, seq))
    sender.publish(_state(LAST, 1))
    _all_in(newest)
    states = newest.read()
    assert {i: states[i].seq for i in (1, 2, LAST)} == {1: 20, 2: 20, LAST: 1}
    # UAVs 1, 2 and the last (and a probe put again, if the first one was late): not the 41 put
    assert 3 <= reader.counters.received - before <= 3 + late_probes
    decoded = reader.counters.received
    assert newest.read() == states and reader.counters.received == decoded
    states[1] = None  # a copy: the reader's own is not touched
    assert newest.read()[1].seq == 20


def test_a_bad_payload_is_counted_when_read_and_one_replaced_is_never_seen(buses, router):
    reader, _ = buses
    newest = reader.newest_states()
    key = keys.state_key(S, 1)
    cut_short = b'{"v": 1, "type": "state"'
    with zenoh.open(client_config(router)) as raw:  # one session: its samples come in order
        def put(state: p.UavState) -> None:
            raw.put(keys.state_key(S, state.id), p.encode(state))

        put(_state(PROBE, 0))
        _routed(newest, put)
        newest.read()
        raw.put(key, cut_short)
        put(_state(1, 1))
        put(_state(LAST, 1))
        _all_in(newest)
        assert newest.read()[1].seq == 1
        assert reader.counters.bad_payloads == 0  # replaced before any read
        raw.put(key, cut_short)
        put(_state(LAST, 2))
        _all_in(newest)
        assert newest.read()[1].seq == 1  # the last good one stays
        assert reader.counters.bad_payloads == 1 and "not valid JSON" in reader.counters.last_bad


def test_wait_for_ends_when_a_state_arrives_or_at_its_timeout(buses):
    reader, sender = buses
    newest = reader.newest_states()
    sender.publish(_state(PROBE, 0))
    _routed(newest, sender.publish)
    assert not newest.wait_for(lambda states: 5 in states, 0.3)
    later = threading.Timer(0.2, lambda: sender.publish(_state(5, 7)))
    later.start()
    try:
        assert newest.wait_for(lambda states: states.get(5) is not None and states[5].seq == 7, TIMEOUT_S)
    finally:
        later.cancel()
