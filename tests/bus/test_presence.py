"""Presence through liveliness tokens: joins and leaves, a SIGKILLed process disappears,
a closed bus leaves."""

from __future__ import annotations

import queue
import signal
import subprocess
import sys
import time

import pytest

from agent.bus.session import SwarmBus
from tests.bus.conftest import READY_TIMEOUT_S, read_line_until, spawn, stop

S = "presence"
TIMEOUT_S = 30.0


def test_join_and_leave_events_in_process(router):
    events: queue.Queue = queue.Queue()
    with SwarmBus(router, S) as watcher_bus:
        watcher = watcher_bus.watch_presence(lambda i: events.put(("join", i)), lambda i: events.put(("leave", i)))
        with SwarmBus(router, S) as agent:
            agent.declare_presence(7)
            assert events.get(timeout=TIMEOUT_S) == ("join", 7)
            assert watcher.members() == {7}
            assert watcher_bus.present_ids() == {7}
        assert events.get(timeout=TIMEOUT_S) == ("leave", 7)
        assert watcher.members() == frozenset()
        assert watcher_bus.present_ids() == frozenset()


def test_existing_members_are_reported_at_declaration(router):
    with SwarmBus(router, S) as a, SwarmBus(router, S) as b:
        a.declare_presence(1)
        b.declare_presence(2)
        with SwarmBus(router, S) as late:
            watcher = late.watch_presence()
            assert watcher.wait_present({1, 2}, TIMEOUT_S)


def test_other_swarms_members_are_not_seen(router):
    with SwarmBus(router, "red") as red, SwarmBus(router, "blue") as blue:
        watcher = red.watch_presence()
        blue.declare_presence(1)
        red.declare_presence(2)
        assert watcher.wait_present({2}, TIMEOUT_S)
        assert red.present_ids() == {2}


def _holder(endpoint: str, uav_id: int) -> subprocess.Popen:
    return spawn([sys.executable, "-m", "tests.bus.member", endpoint, S, str(uav_id)])


@pytest.mark.e2e
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM])
def test_a_killed_member_process_leaves(router_process, sig):
    endpoint, _ = router_process
    events: queue.Queue = queue.Queue()
    with SwarmBus(endpoint, S) as bus:
        watcher = bus.watch_presence(lambda i: events.put(("join", i)), lambda i: events.put(("leave", i, time.monotonic())))
        procs = [_holder(endpoint, 11), _holder(endpoint, 12)]
        try:
            for proc in procs:
                read_line_until(proc, lambda l: l.startswith("ready "), READY_TIMEOUT_S)
            assert watcher.wait_present({11, 12}, READY_TIMEOUT_S)
            killed_at = time.monotonic()
            procs[0].send_signal(sig)
            procs[0].wait(TIMEOUT_S)
            event = None
            while event is None or event[0] != "leave":
                event = events.get(timeout=TIMEOUT_S)
            assert event[1] == 11
            # SIGKILL gives no chance to say goodbye: the router notices the dead link; both
            # ways this is far faster than the transport lease (about 10 s), which the 8 s
            # bound tells apart from a frozen process
            assert event[2] - killed_at < 8.0
            assert watcher.members() == {12}
        finally:
            for proc in procs:
                stop(proc)
                proc.stdout.close()
                proc.stderr.close()
    assert procs[0].returncode == (-signal.SIGKILL if sig == signal.SIGKILL else 143)
