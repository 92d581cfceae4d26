"""A flood on the secure bus does not grow an agent's memory without bound.

The most a stolen agent credential may publish is its own state and stats. Agent 2's
credentials, holding UAV 2's presence (so that agent 1 takes its states), flood agent 2's state key (valid states and hostile payloads, as fast as Zenoh
takes them) at a real swarm-agent 1 process, in a warm-up and three flood phases. Resident
memory moves by a few MB from phase to phase (the allocator, and eclipse-zenoh's own buffers,
which grow by some MB per flood whatever its size: tests/faults/test_resource_bounds.py), so
the bound is on the growth over the last two phases: under MAX_GROWTH_KB, about 360 bytes per
payload. Anything the agent kept per payload (a decoded state is a dataclass with lists, over
a kilobyte) fails it. Agent 1's own stats count every hostile payload as dropped.
"""

from __future__ import annotations

import random
import subprocess
import sys
import threading
import time

import pytest
import zenoh

from agent.bus.payloads import UavStats, encode, key_for
from agent.bus.session import SwarmBus
from tests import processes
from tests.security.bus_clients import state
from tests.security.conftest import SWARM, free_port

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(300)]

WARMUP = (5_000, 500)  # (valid states, hostile payloads)
FLOOD = (20_000, 2_000)  # of each of the three flood phases
MAX_GROWTH_KB = 16_000  # over the last two flood phases (44 000 payloads); 8.5 MB measured


def _rss_kb(pid: int) -> int:
    with open(f"/proc/{pid}/status") as f:
        return next(int(line.split()[1]) for line in f if line.startswith("VmRSS:"))


def _hostile(rng: random.Random, seq: int) -> bytes:
    """A state with two random bytes changed and a NUL put in: JSON allows a NUL nowhere, so it
    is always a drop."""
    data = bytearray(encode(state(2, seq=seq)))
    for _ in range(2):
        data[rng.randrange(len(data))] = rng.randrange(256)
    data[rng.randrange(len(data))] = 0
    return bytes(data)


class StatsWatch:
    """Agent 1's newest UavStats, as the ground station sees them."""

    def __init__(self, gs: SwarmBus) -> None:
        self._cond = threading.Condition()
        self.latest: UavStats | None = None
        gs.on_stats(self._on_stats)

    def _on_stats(self, stats: UavStats, _recv_s: float) -> None:
        if stats.id == 1:
            with self._cond:
                self.latest = stats
                self._cond.notify_all()

    def wait_bad_payloads(self, at_least: int, timeout_s: float) -> UavStats:
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while self.latest is None or self.latest.bad_payloads < at_least:
                left = deadline - time.monotonic()
                assert left > 0, f"agent 1 counted {self.latest and self.latest.bad_payloads} bad payloads, " \
                                 f"expected {at_least}"
                self._cond.wait(left)
            return self.latest

    def hears(self) -> bool:
        """Whether agent 1's stats say its process has received a state."""
        with self._cond:
            return self.latest is not None and self.latest.states_heard > 0


def test_a_flood_of_one_agents_keys_leaves_another_agents_memory_bounded(layout, router, tmp_path):
    rng = random.Random(11)
    log = open(tmp_path / "agent.log", "w")
    agent = subprocess.Popen(
        [sys.executable, "-m", "agent.cli", "--id", "1", "--vehicle", f"udpout://127.0.0.1:{free_port()}",
         "--zenoh", str(layout.agent_config(1)), "--swarm", SWARM],
        stdout=subprocess.PIPE, stderr=log, text=True)
    try:
        assert "ready" in agent.stdout.readline()
        with SwarmBus(str(layout.groundstation_config), swarm=SWARM) as gs, \
                SwarmBus(str(layout.agent_config(2)), swarm=SWARM) as flooder:
            watch = StatsWatch(gs)
            key = key_for(SWARM, state(2, seq=0))
            seq, hostile_sent, rss = 0, 0, []
            # A member, as a stolen credential may be: agent 1 (no position, no topology) takes
            # the states of a member that holds no region token wherever it is (agent.interest);
            # once its stats show one heard, its subscription is in place
            flooder.declare_presence(2)
            deadline = time.monotonic() + 60
            while not watch.hears():
                assert time.monotonic() < deadline, "agent 1 never heard UAV 2's states"
                flooder.session.put(key, encode(state(2, seq=seq)))
                seq += 1
                time.sleep(0.05)  # a state every 50 ms until its 1 Hz stats say one arrived
            t0 = time.monotonic()
            for valid, hostile in (WARMUP, FLOOD, FLOOD, FLOOD):
                for n in range(valid):
                    if n % (valid // hostile) == 0:
                        flooder.session.put(key, _hostile(rng, seq),
                                            congestion_control=zenoh.CongestionControl.BLOCK)
                        hostile_sent += 1
                    flooder.session.put(key, encode(state(2, seq=seq)),
                                        congestion_control=zenoh.CongestionControl.BLOCK)
                    seq += 1
                # Its stats (1 Hz) show when agent 1 has been through the phase's payloads.
                got = watch.wait_bad_payloads(hostile_sent, timeout_s=120)
                rss.append(_rss_kb(agent.pid))
            elapsed_s = time.monotonic() - t0
        print(f"\nflood: {seq + hostile_sent} payloads in {elapsed_s:.1f} s; agent 1 RSS (kB) "
              f"after each phase {rss}; {got.bad_payloads} dropped and counted", file=sys.stderr)
        assert got.bad_payloads == hostile_sent  # every hostile one: mutated bytes never pass
        assert rss[-1] - rss[1] < MAX_GROWTH_KB
        assert agent.poll() is None
    finally:
        processes.stop(agent, timeout_s=30)
        agent.stdout.close()
        log.close()
