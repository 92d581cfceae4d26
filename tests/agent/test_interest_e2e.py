"""An agent receives the states it needs and not the swarm's (agent.interest, agent.host), with
a real Zenoh router, a real simvehicle process, the agents hosted in this test's process, and
other UAVs as bare bus sessions of their own (presence and region tokens, states).

One agent, UAV 1, and four others:

- 2, a topology neighbour far away: received;
- 3, near (the agent's own cell): received, then forgotten once it flies out of reach;
- 4, far and no neighbour: not received, until its token moves near;
- 5, present with no region token (an agent that holds none): received wherever it is.

With ``all_states`` the same agent receives every one of them.

Two co-hosted agents, UAVs 1 and 2 (neighbours, on one session), and far UAVs 3, the
neighbour of 1 only, and 4, of 2 only: the process takes both, but each agent only its own
neighbour's, until 4 comes near (into 1's reach too); once 4 is far again, 1 forgets it while
2 takes it on. Once 4's agent has died, 1, made its neighbour, is handed 4's last state from
2's table.
"""

from __future__ import annotations

import asyncio
import contextlib
import subprocess
import threading
import time

import pytest
import zenoh

from agent.app import Agent, AgentOptions
from agent.bus import zconfig
from agent.bus.payloads import OriginSetting, TopologySetting, UavState
from agent.bus.session import SwarmBus
from agent.host import AgentHost
from tests import processes
from tests.agent.swarm_harness import HOME, READY_TIMEOUT_S, _bin, _read_ready, free_tcp_port

pytestmark = pytest.mark.e2e

SWARM = "interest"
FAR_M = 400.0  # well beyond reach (sensing radius 20 m plus 16 m of closing)
WAIT_S = 30.0


@pytest.fixture
def vehicles(tmp_path):
    log = open(tmp_path / "simvehicle.log", "w")
    home = ",".join(repr(c) for c in HOME)
    proc = processes.popen([_bin("simvehicle"), "--count", "2", "--listen", "udpin://127.0.0.1:0",
                            f"--home={home}", "--seed", "3"], stdout=subprocess.PIPE, stderr=log, text=True)
    log.close()
    try:
        found = _read_ready(proc, r"sysid=(\d+) url=(\S+)", 2, READY_TIMEOUT_S, "simvehicle")
        yield {int(m.group(1)): m.group(2) for m in found}
    finally:
        processes.stop(proc)
        proc.stdout.close()


class Fake:
    """Another UAV: its own session, presence, region token (unless ``placed`` is False)."""

    def __init__(self, endpoint: str, uav_id: int, placed: bool = True) -> None:
        self.bus = SwarmBus(endpoint, SWARM).open()
        self.uav_id, self.placed, self.seq = uav_id, placed, 0
        self.bus.declare_presence(uav_id)

    def publish_at(self, pos) -> None:
        if self.placed:
            self.bus.place(self.uav_id, pos)
        self.bus.publish(UavState(id=self.uav_id, seq=self.seq, stamp_s=time.time(), pos_ned_m=pos,
                                  vel_ned_mps=(0.0, 0.0, 0.0), mode="hold", armed=True))
        self.seq += 1


def _on_loop(loop, fn):
    async def call():
        return fn()
    return asyncio.run_coroutine_threadsafe(call(), loop).result(10)


def _wait(pred, what: str) -> None:
    deadline = time.monotonic() + WAIT_S
    while not pred():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.02)


@contextlib.contextmanager
def _hosted(agents):
    """The agents hosted on their own loop in a thread, stopped (and joined) on leaving."""
    host = AgentHost(agents)
    loop = asyncio.new_event_loop()
    thread = threading.Thread(target=lambda: loop.run_until_complete(host.run()))
    thread.start()
    try:
        yield host, loop
    finally:
        loop.call_soon_threadsafe(host.stop)
        thread.join(60)
        loop.close()
        assert not thread.is_alive()


class Scene:
    """The fakes, where each one is, and what the hosted agents' tables hold of them."""

    def __init__(self, hosted, fakes: list[Fake], where: dict) -> None:
        (self.host, self.loop), self.fakes, self.where = hosted, fakes, where

    def known(self, agent) -> set[int]:
        return set(_on_loop(self.loop, agent.table.known_ids))

    def newest(self, agent, j) -> int:
        hist = _on_loop(self.loop, lambda: agent.table._history.get(j))
        return hist[-1].seq if hist else -1

    def round_of_states(self) -> None:
        for fake in self.fakes:
            fake.publish_at(self.where[fake.uav_id])

    def heard_round(self, needs: dict) -> None:
        """Publish until a round has reached each agent of ``needs`` from each of its fakes."""
        seqs = {f.uav_id: f.seq for f in self.fakes}

        def done():
            self.round_of_states()
            return all(self.newest(agent, j) >= seqs[j] for agent, ids in needs.items() for j in ids)
        _wait(done, f"states of {[(a.uav_id, sorted(ids)) for a, ids in needs.items()]}")

    def routed(self, expected: dict[int, set[int]]) -> None:
        """Publish until the host hands the states of each id of ``expected`` to those agents:
        its interest has seen the fakes' tokens where they are now (a state that came before
        its fake's first token went, as one of a UAV with no cell, to every agent)."""
        def takers():
            return {j: {a.uav_id for a in self.host._interest.takers(j)} for j in expected}
        _wait(lambda: (self.round_of_states(), _on_loop(self.loop, takers) == expected)[1],
              f"the states of {sorted(expected)} handed to {expected}")

    def forgotten(self, agent, j) -> None:
        _wait(lambda: (self.round_of_states(), j not in self.known(agent))[1],
              f"UAV {j} forgotten by UAV {agent.uav_id}")


def _settle(endpoint: str, agents, topology: TopologySetting):
    """The origin and ``topology`` published; the agents' positions and topology: (n, e) of
    the first agent's position."""
    with SwarmBus(endpoint, SWARM) as gs:
        assert gs.watch_presence().wait_present({a.uav_id for a in agents}, READY_TIMEOUT_S)
        gs.publish(OriginSetting(lat_deg=HOME[0], lon_deg=HOME[1], alt_m=HOME[2]))
        gs.publish(topology)
        _wait(lambda: all(a.pos_ned_m is not None and a.settings.config.w is not None for a in agents),
              "the agents' own swarm-frame positions and topology")
    n, e, _ = agents[0].pos_ned_m
    return n, e


@pytest.mark.parametrize("all_states", [False, True], ids=["by-interest", "all-states"])
def test_an_agent_takes_its_neighbours_and_the_uavs_in_reach(vehicles, all_states):
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    with zenoh.open(zconfig.router_config([endpoint])):
        agent = Agent(AgentOptions(uav_id=1, vehicle_url=vehicles[1], zenoh=endpoint, swarm=SWARM,
                                   all_states=all_states))
        fakes = []
        try:
            with _hosted([agent]) as hosted:
                n, e = _settle(endpoint, [agent], TopologySetting(
                    n=5, edges=[(1, 2), (2, 3), (3, 4), (4, 5)], name="chain"))
                near, far = (n + 3.0, e, -5.0), (n + FAR_M, e, -5.0)
                fakes = [Fake(endpoint, j) for j in (2, 3, 4)] + [Fake(endpoint, 5, placed=False)]
                scene = Scene(hosted, fakes, {2: far, 3: near, 4: far, 5: far})

                scene.heard_round({agent: {2, 3, 5} | ({4} if all_states else set())})
                if not all_states:
                    scene.routed({4: set()})
                # a round of every fake is out, and the later ones of 2, 3 and 5 came in: 4's
                # would have too, were it subscribed
                assert (4 in scene.known(agent)) == all_states

                scene.where[4] = near
                moved = time.monotonic()
                scene.heard_round({agent: {2, 3, 4, 5}})
                print(f"UAV 4 heard {time.monotonic() - moved:.3f} s after its token moved near")

                scene.where[3] = far
                if all_states:
                    scene.heard_round({agent: {2, 3, 4, 5}})
                    assert scene.known(agent) == {2, 3, 4, 5}
                else:
                    scene.forgotten(agent, 3)
                    scene.heard_round({agent: {2, 4, 5}})
                    assert 3 not in scene.known(agent)
        finally:
            for fake in fakes:
                fake.bus.close()


def test_co_hosted_agents_take_only_the_states_each_one_needs(vehicles):
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    with zenoh.open(zconfig.router_config([endpoint])):
        one, two = (Agent(AgentOptions(uav_id=i, vehicle_url=vehicles[i], zenoh=endpoint, swarm=SWARM))
                    for i in (1, 2))
        fakes = []
        try:
            with _hosted([one, two]) as hosted:
                n, e = _settle(endpoint, [one, two], TopologySetting(
                    n=4, edges=[(3, 1), (1, 2), (2, 4)], name="chain"))
                near, far = (n + 3.0, e, -5.0), (n + FAR_M, e, -5.0)
                fakes = [Fake(endpoint, 3), Fake(endpoint, 4)]
                scene = Scene(hosted, fakes, {3: far, 4: far})

                # each agent takes its co-hosted neighbour's states (from the same session)...
                _wait(lambda: 2 in scene.known(one) and 1 in scene.known(two), "the co-hosted agents' states")
                # ... and, of the two the process takes, only its own neighbour's
                scene.heard_round({one: {3}, two: {4}})
                scene.routed({3: {1}, 4: {2}})
                assert 4 not in scene.known(one) and 3 not in scene.known(two)

                scene.where[4] = near  # within 1's reach (and 2's)
                scene.heard_round({one: {3, 4}, two: {4}})
                assert 3 not in scene.known(two)

                scene.where[4] = far  # out of 1's reach; still 2's neighbour
                scene.forgotten(one, 4)
                scene.heard_round({one: {3}, two: {4}})  # 4's later states go to 2 alone
                assert 4 not in scene.known(one) and 3 not in scene.known(two)

                # 4's agent dies (its tokens go), then 1 comes to want it too (a new topology):
                # no more states of 4 will come, 1 is handed the last one 2 heard
                last = scene.newest(two, 4)
                fakes.pop().bus.close()
                with SwarmBus(endpoint, SWARM) as gs:
                    gs.publish(TopologySetting(n=4, edges=[(3, 1), (1, 2), (2, 4), (1, 4)], name="chain+"))
                    _wait(lambda: scene.newest(one, 4) == last, "UAV 4's last state handed to UAV 1")
                assert scene.newest(two, 4) == last
        finally:
            for fake in fakes:
                fake.bus.close()
