"""NewestStates (``SwarmBus.newest_states()``) over real Zenoh sessions through a real router:
each UAV's newest state, decoded when read, never a state that a newer one replaced before
the read; bad payloads counted as the bus counts them; waits that end on arrival or timeout.

Arrival is known without reading from ``arrived`` (samples in, read or not): the publisher is
one session, so its samples reach the one subscriber in the order put.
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


def _state(uav_id: int, seq: int) -> p.UavState:
    return p.UavState(id=uav_id, seq=seq, stamp_s=time.time(), pos_ned_m=[seq, uav_id, -10],
                      vel_ned_mps=[0, 0, 0], mode="formation")


@pytest.fixture
def buses(router):
    with SwarmBus(router, S) as reader, SwarmBus(router, S) as sender:
        yield reader, sender


def _arrived(newest, count: int) -> None:
    assert wait_until(lambda: newest.arrived >= count, TIMEOUT_S), f"{newest.arrived} of {count} arrived"


def _subscribed(newest, sender: SwarmBus) -> None:
    """Wait until the router routes the sender's states to the reader (a probe state, read)."""
    sender.publish(_state(9, 0))
    assert newest.wait_for(lambda states: 9 in states, TIMEOUT_S)


def test_a_read_decodes_each_uavs_newest_state_once(buses):
    reader, sender = buses
    newest = reader.newest_states()
    _subscribed(newest, sender)
    before = reader.counters.received
    for seq in range(1, 21):
        for uav_id in (1, 2):
            sender.publish(_state(uav_id, seq))
    _arrived(newest, 1 + 40)
    states = newest.read()
    assert {i: s.seq for i, s in states.items()} == {1: 20, 2: 20, 9: 0}
    assert reader.counters.received == before + 2  # the 38 replaced ones were never decoded
    assert newest.read() == states and reader.counters.received == before + 2
    states[1] = None  # a copy: the reader's own is not touched
    assert newest.read()[1].seq == 20


def test_a_bad_payload_is_counted_when_read_and_one_replaced_is_never_seen(buses, router):
    reader, _ = buses
    newest = reader.newest_states()
    key = keys.state_key(S, 1)
    cut_short = b'{"v": 1, "type": "state"'
    with zenoh.open(client_config(router)) as raw:  # one session: its samples come in order
        raw.put(keys.state_key(S, 9), p.encode(_state(9, 0)))
        assert newest.wait_for(lambda states: 9 in states, TIMEOUT_S)
        raw.put(key, cut_short)
        raw.put(key, p.encode(_state(1, 1)))
        _arrived(newest, 3)
        assert newest.read()[1].seq == 1
        assert reader.counters.bad_payloads == 0  # replaced before any read
        raw.put(key, cut_short)
        _arrived(newest, 4)
        assert newest.read()[1].seq == 1  # the last good one stays
        assert reader.counters.bad_payloads == 1 and "not valid JSON" in reader.counters.last_bad


def test_wait_for_ends_when_a_state_arrives_or_at_its_timeout(buses):
    reader, sender = buses
    newest = reader.newest_states()
    _subscribed(newest, sender)
    assert not newest.wait_for(lambda states: 5 in states, 0.3)
    later = threading.Timer(0.2, lambda: sender.publish(_state(5, 7)))
    later.start()
    try:
        assert newest.wait_for(lambda states: states.get(5) is not None and states[5].seq == 7, TIMEOUT_S)
    finally:
        later.cancel()

