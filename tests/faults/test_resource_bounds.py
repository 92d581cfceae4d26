"""Floods during formation flight: memory stays bounded and the target keeps working.

Each flood is bounded in count and time, seeded, and on loopback. It is sent twice: the
first one may grow the target's RSS (allocator arenas, Zenoh buffers and queues reaching
their working size); the second, identical one must add almost nothing (SECOND_FLOOD_KIB),
which is what "does not grow without bound" means for a process that retained anything per
message (20 000 messages of ~1 KiB each would show as tens of MiB). The figures printed are
the RSS (VmRSS of /proc/PID/status) before and after each flood.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.faults.fault_swarm import rss_kib, udp_ports_of
from tests.faults.floods import flood_udp
from tests.faults.flight import FRESH_S, assert_healthy, wait_formed

pytestmark = pytest.mark.e2e

REPO = Path(__file__).resolve().parents[2]
BUS_FLOOD_COUNT = 20_000
UDP_FLOOD_COUNT = 100_000
FLOOD_MAX_S = 30.0
FIRST_FLOOD_KIB = 32 * 1024  # warm-up allowance of the first flood
SECOND_FLOOD_KIB = 4 * 1024  # what a second, identical flood may add
UDP_SOURCES = 64
# The target kept working: its states never stopped for longer than this (wall seconds). On a
# loaded two-core machine gaps of 2-3 s were measured under a flood; a stalled or wedged
# process shows as a gap of the whole flood.
MAX_STATE_GAP_S = 10.0


class MemoryGrew(AssertionError):
    """The target's RSS grew past its bound."""


def max_state_gap_s(swarm, uav_id: int, t0_s: float) -> float:
    stamps = [st.stamp_s for _t, st in swarm.history_since(t0_s) if st.id == uav_id]
    return max((b - a for a, b in zip(stamps, stamps[1:])), default=float("inf"))


def twice(flood, pids: dict[str, int]) -> dict[str, tuple[int, int, int]]:
    """Run ``flood`` twice; the RSS in KiB of each pid before, after one and after two."""
    before = {name: rss_kib(pid) for name, pid in pids.items()}
    flood(1)
    middle = {name: rss_kib(pid) for name, pid in pids.items()}
    flood(2)
    return {name: (before[name], middle[name], rss_kib(pid)) for name, pid in pids.items()}


def check_bounded(rss: dict[str, tuple[int, int, int]], what: str) -> None:
    for name, (before, middle, after) in rss.items():
        print(f"{what}: {name} RSS {before / 1024:.1f} -> {middle / 1024:.1f} -> {after / 1024:.1f} MiB")
        if middle - before >= FIRST_FLOOD_KIB:
            raise MemoryGrew(f"{name} grew {(middle - before) / 1024:.1f} MiB in the first flood")
        if after - middle >= SECOND_FLOOD_KIB:
            raise MemoryGrew(f"{name} grew {(after - middle) / 1024:.1f} MiB in the second flood")


def survived(swarm, target: int, t0: float, rss: dict[str, tuple[int, int, int]], what: str) -> None:
    """After a flood: ``target`` kept publishing its states, memory stayed bounded, the V
    formed again and every process is healthy."""
    gap = max_state_gap_s(swarm, target, t0)
    print(f"{what}: longest gap between UAV {target}'s states {gap:.2f} s")
    assert gap < MAX_STATE_GAP_S
    check_bounded(rss, what)
    wait_formed(swarm, f"the V after the {what}")
    assert_healthy(swarm)


def bus_flood(swarm, kind: str):
    """A flood of ``kind`` ("state", "intruder") from its own process, for :func:`twice`."""
    def flood(seed: int) -> None:
        r = subprocess.run([sys.executable, "-m", "tests.faults.floods", swarm.endpoint, swarm.name,
                            str(BUS_FLOOD_COUNT), str(FLOOD_MAX_S), str(seed), kind],
                           cwd=REPO, capture_output=True, text=True, timeout=FLOOD_MAX_S + 60)
        assert r.returncode == 0, r.stderr
        print(f"{kind}: {r.stdout.strip()}")
    return flood


def test_a_bus_flood_on_state_keys(swarm):
    target = 2
    bad0, shed0 = swarm.stats[target].bad_payloads, swarm.stats[target].bus_shed
    t0 = time.time()
    rss = twice(bus_flood(swarm, "state"), {f"agent {target}": swarm.agents[target].pid, "router": swarm.router.pid})
    # The bad half reached the agent and was counted, not fatal.
    stats = swarm.wait_for(lambda _, s: s[target].stamp_s > time.time() - FRESH_S and s, 10, "fresh stats")
    bad = stats[target].bad_payloads - bad0
    print(f"bus flood: agent {target} counted {bad} bad payloads, shed {stats[target].bus_shed - shed0} samples "
          "its loop had no time for")
    assert bad > BUS_FLOOD_COUNT // 4  # of the 2 x 10 000 bad ones, most arrived (DROP may shed some)
    survived(swarm, target, t0, rss, "bus flood")


def test_a_bus_flood_of_intruder_names(swarm):
    """Every agent keeps intruder tracks by name: 2 x 20 000 names must not be 40 000 tracks
    (agent.app.MAX_INTRUDER_TRACKS). They stand far off, out of every sensing range."""
    target = 3
    t0 = time.time()
    rss = twice(bus_flood(swarm, "intruder"), {f"agent {target}": swarm.agents[target].pid})
    survived(swarm, target, t0, rss, "intruder flood")


def test_a_datagram_flood_at_a_simvehicle(swarm):
    target = 1
    host, port = swarm.urls[target].split("://", 1)[1].rsplit(":", 1)
    t0 = time.time()

    def flood(seed: int) -> None:
        sent, took_s = flood_udp((host, int(port)), UDP_FLOOD_COUNT, FLOOD_MAX_S, seed=seed,
                                 target_sysid=target, sources=UDP_SOURCES)
        print(f"udp flood: {sent} datagrams from {UDP_SOURCES} ports in {took_s:.1f} s")
        assert sent > UDP_FLOOD_COUNT // 2
        # the vehicle answered through it: its position stream kept reaching the watch
        assert time.time() - swarm.watch.last_heard_s(target) < FRESH_S

    rss = twice(flood, {"simvehicle": swarm.vehicles.pid})
    survived(swarm, target, t0, rss, "udp flood at a simvehicle")


def test_a_datagram_flood_at_an_agents_vehicle_port(swarm):
    """The agent's vehicle socket is a connected UDP socket (agent.vehicle.transports.
    UdpOutTransport): the kernel drops datagrams from any address but its vehicle's, so the
    flood must not reach the agent at all."""
    target = 4
    pid = swarm.agents[target].pid
    (port,) = udp_ports_of(pid)  # the agent's one UDP socket: its vehicle link
    t0 = time.time()

    def flood(seed: int) -> None:
        sent, took_s = flood_udp(("127.0.0.1", port), UDP_FLOOD_COUNT, FLOOD_MAX_S, seed=seed,
                                 target_sysid=target, sources=UDP_SOURCES)
        print(f"udp flood at agent {target}'s port {port}: {sent} datagrams in {took_s:.1f} s")
        assert sent > UDP_FLOOD_COUNT // 2

    rss = twice(flood, {f"agent {target}": pid})
    survived(swarm, target, t0, rss, "udp flood at an agent")
    assert swarm.stats[target].vehicle_link_up
