"""Floods during formation flight: memory stays bounded and the target keeps working.

Each flood is bounded in count and time, seeded, and on loopback. It is sent FLOODS times.
The first may grow the target's RSS a lot (allocator arenas, Zenoh buffers and queues
reaching their working size: WARM_UP_KIB). After it, a process that retained anything per
message grows with every flood (20 000 messages of ~1 KiB each would be ~20 MiB a flood),
while a bounded one grows now and then, in steps: a working set that peaks higher once,
a backlog still being read when RSS is taken. Measured on a flying agent, ten state-key
floods in a row, RSS settled after each: 65 -> 67 -> 67 -> 65 -> 76 -> 76 -> 75 -> 75 -> 79
-> 75 MiB (one step of 11 MiB at the fifth, none after it), and a second flood alone had
grown up to 4.7 MiB (a failure of the old two-flood check). So the figure checked is the
RSS growth per flood past the first WARM_FLOODS, as the least-squares slope of RSS against
the flood (FLOOD_KIB): swings of some MiB up and down do not move it, retention of ~100
bytes or more per message does. The figures printed are the RSS (VmRSS of
/proc/PID/status) before the first flood and after each.
"""

from __future__ import annotations

import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from agent.bus.payloads import LinksSetting, new_revision
from tests.faults.fault_swarm import rss_kib, udp_ports_of
from tests.faults.floods import flood_udp
from tests.faults.flight import FRESH_S, assert_healthy, wait_formed

pytestmark = pytest.mark.e2e

REPO = Path(__file__).resolve().parents[2]
BUS_FLOOD_COUNT = 20_000
UDP_FLOOD_COUNT = 100_000
EXACT_BAD_COUNT = 2_000
FLOOD_MAX_S = 30.0
FLOODS = 6
# The state flood's target (a flying agent, its states batched) warms up over several floods
# and then goes up and down by some MiB: 121.4 -> 130.9 -> 137.2 -> 136.7 -> 140.4 -> 144.4 ->
# 141.2 -> 144.5 -> 140.9 MiB in one CI run, whose median growth after the first flood (3.2 MiB,
# the check before) was the swings'; over the last four floods it is 0.
STATE_FLOODS = 8
WARM_UP_KIB = 32 * 1024  # what the first flood may add
FLOOD_KIB = 2 * 1024  # RSS growth per flood past the warm-up
WARM_FLOODS = 2  # floods that may warm the target up (a batched agent: two or three)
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


def caught_up(swarm, ids) -> None:
    """Wait until agents ``ids`` have taken what a flood left queued for them: a setting sent
    after the flood's sender has gone reaches each behind the flood (one router link, in
    order) and is run after it (the bus hands samples on in order). An RSS read before counts
    the backlog still queued: a step of 7.7 MiB at the last of six intruder floods, with
    another test run beside it, gave a slope of 2.3 MiB per flood; the run after it went
    down again at its end."""
    links = swarm.bus.fetch_settings().get("links") or LinksSetting()
    marker = replace(links, revision=new_revision())  # the links as they are, a newer revision
    swarm.publish(marker)
    swarm.wait_for(lambda st, _: all(st[i].revisions.get("links", -1) >= marker.revision for i in ids),
                   60, f"agents {list(ids)} running a setting sent after the flood")


def repeated(flood, pids: dict[str, int], floods: int = FLOODS, *, swarm=None,
             agents: tuple[int, ...] = ()) -> dict[str, list[int]]:
    """Run ``flood`` ``floods`` times; the RSS in KiB of each pid before the first and after
    each, read once ``agents`` have caught up with the flood (:func:`caught_up`)."""
    rss = {name: [rss_kib(pid)] for name, pid in pids.items()}
    for seed in range(1, floods + 1):
        flood(seed)
        if agents:
            caught_up(swarm, agents)
        for name, pid in pids.items():
            rss[name].append(rss_kib(pid))
    return rss


def check_bounded(rss: dict[str, list[int]], what: str) -> None:
    for name, series in rss.items():
        print(f"{what}: {name} RSS " + " -> ".join(f"{kib / 1024:.1f}" for kib in series) + " MiB")
        growth = np.diff(series)
        if growth[0] >= WARM_UP_KIB:
            raise MemoryGrew(f"{name} grew {growth[0] / 1024:.1f} MiB in the first flood")
        # past the warm-up (WARM_FLOODS), the least-squares slope of RSS against the flood: a
        # process that keeps something per message grows by as much with every flood; a
        # bounded one swings up and down by some MiB (working sets, a backlog still being
        # read), which a median of four differences took for growth (2.5 MiB from swings of
        # +5.2, -4.5, +4.5, +0.6 in a local CI run whose slope was 1.1 MiB per flood)
        late = np.asarray(series[WARM_FLOODS:], dtype=float)
        slope = float(np.polyfit(np.arange(len(late)), late, 1)[0])
        if slope >= FLOOD_KIB:
            raise MemoryGrew(f"{name} grew {slope / 1024:.1f} MiB per flood over the last {len(late) - 1}")


def survived(swarm, target: int, t0: float, rss: dict[str, list[int]], what: str) -> None:
    """After a flood: ``target`` kept publishing its states, memory stayed bounded, the V
    formed again and every process is healthy."""
    gap = max_state_gap_s(swarm, target, t0)
    print(f"{what}: longest gap between UAV {target}'s states {gap:.2f} s")
    assert gap < MAX_STATE_GAP_S
    check_bounded(rss, what)
    wait_formed(swarm, f"the V after the {what}")
    assert_healthy(swarm)


def bus_flood(swarm, kind: str):
    """A flood of ``kind`` ("state", "intruder") from its own process, for :func:`repeated`."""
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
    rss = repeated(bus_flood(swarm, "state"), {f"agent {target}": swarm.agents[target].pid, "router": swarm.router.pid},
                   STATE_FLOODS, swarm=swarm, agents=(target,))
    stats = swarm.wait_for(lambda _, s: s[target].stamp_s > time.time() - FRESH_S and s, 10, "fresh stats")
    bad = stats[target].bad_payloads - bad0
    print(f"bus flood: agent {target} counted {bad} of the {STATE_FLOODS * BUS_FLOOD_COUNT // 2} bad payloads sent "
          f"(the flood sheds under congestion), shed {stats[target].bus_shed - shed0} samples its loop had no time for")
    assert bad > 0
    survived(swarm, target, t0, rss, "bus flood")
    # Every bad payload that reaches it is counted and dropped: a set sent without shedding on
    # the key of a UAV it listens to (its neighbour, within reach in the V) is counted to the last one (the share of a flood that gets through depends on the load:
    # 21 251 of 60 000 in one run, 14 064 in another at a load average near 38).
    bad1 = swarm.stats[target].bad_payloads
    neighbour = 1
    r = subprocess.run([sys.executable, "-m", "tests.faults.floods", swarm.endpoint, swarm.name,
                        str(EXACT_BAD_COUNT), str(FLOOD_MAX_S), "99", "bad", str(neighbour)],
                       cwd=REPO, capture_output=True, text=True, timeout=FLOOD_MAX_S + 60)
    assert r.returncode == 0 and f"flooded {EXACT_BAD_COUNT} messages" in r.stdout, (r.stdout, r.stderr)
    swarm.wait_for(lambda _, s: s[target].bad_payloads >= bad1 + EXACT_BAD_COUNT, 30,
                   f"agent {target} counting all {EXACT_BAD_COUNT} bad payloads sent without shedding")
    assert swarm.stats[target].bad_payloads == bad1 + EXACT_BAD_COUNT


def test_a_bus_flood_of_intruder_names(swarm):
    """Every agent keeps intruder tracks by name: FLOODS x 20 000 names must not be as many tracks
    (agent.app.MAX_INTRUDER_TRACKS). They stand far off, out of every sensing range."""
    target = 3
    t0 = time.time()
    rss = repeated(bus_flood(swarm, "intruder"), {f"agent {target}": swarm.agents[target].pid},
                   swarm=swarm, agents=(target,))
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

    rss = repeated(flood, {"simvehicle": swarm.vehicles.pid})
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

    rss = repeated(flood, {f"agent {target}": pid})
    survived(swarm, target, t0, rss, "udp flood at an agent")
    assert swarm.stats[target].vehicle_link_up
