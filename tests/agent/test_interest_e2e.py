"""An agent receives the states it needs and not the swarm's (agent.interest, agent.host), with
a real Zenoh router, a real simvehicle process, the agent hosted in this test's process, and
four other UAVs as bare bus sessions of their own (presence and region tokens, states):

- 2, a topology neighbour far away: received;
- 3, near (the agent's own cell): received, then forgotten once it flies out of reach;
- 4, far and no neighbour: not received, until its token moves near;
- 5, present with no region token (an agent that holds none): received wherever it is.

With ``all_states`` the same agent receives every one of them.
"""

from __future__ import annotations

import asyncio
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
def vehicle(tmp_path):
    log = open(tmp_path / "simvehicle.log", "w")
    home = ",".join(repr(c) for c in HOME)
    proc = processes.popen([_bin("simvehicle"), "--count", "1", "--listen", "udpin://127.0.0.1:0",
                            f"--home={home}", "--seed", "3"], stdout=subprocess.PIPE, stderr=log, text=True)
    log.close()
    try:
        found = _read_ready(proc, r"sysid=(\d+) url=(\S+)", 1, READY_TIMEOUT_S, "simvehicle")
        yield found[0].group(2)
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


@pytest.mark.parametrize("all_states", [False, True], ids=["by-interest", "all-states"])
def test_an_agent_takes_its_neighbours_and_the_uavs_in_reach(vehicle, all_states):
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    with zenoh.open(zconfig.router_config([endpoint])):
        agent = Agent(AgentOptions(uav_id=1, vehicle_url=vehicle, zenoh=endpoint, swarm=SWARM,
                                   all_states=all_states))
        host = AgentHost([agent])
        loop = asyncio.new_event_loop()
        thread = threading.Thread(target=lambda: loop.run_until_complete(host.run()))
        thread.start()
        fakes = []
        try:
            with SwarmBus(endpoint, SWARM) as gs:
                assert gs.watch_presence().wait_present({1}, READY_TIMEOUT_S)
                gs.publish(OriginSetting(lat_deg=HOME[0], lon_deg=HOME[1], alt_m=HOME[2]))
                gs.publish(TopologySetting(n=5, edges=[(1, 2), (2, 3), (3, 4), (4, 5)], name="chain"))
                _wait(lambda: agent.pos_ned_m is not None and agent.settings.config.w is not None,
                      "the agent's own swarm-frame position and topology")
                n, e, _ = agent.pos_ned_m
                near, far = (n + 3.0, e, -5.0), (n + FAR_M, e, -5.0)
                fakes = [Fake(endpoint, 2), Fake(endpoint, 3), Fake(endpoint, 4), Fake(endpoint, 5, placed=False)]
                where = {2: far, 3: near, 4: far, 5: far}

                def known():
                    return set(_on_loop(loop, agent.table.known_ids))

                def round_of_states():
                    for fake in fakes:
                        fake.publish_at(where[fake.uav_id])

                def heard_round(ids) -> None:
                    """Publish until a round has reached the agent from each of ``ids``."""
                    def newest(j):
                        hist = _on_loop(loop, lambda: agent.table._history.get(j))
                        return hist[-1].seq if hist else -1
                    seqs = {f.uav_id: f.seq for f in fakes}

                    def done():
                        round_of_states()
                        return all(newest(j) >= seqs[j] for j in ids)
                    _wait(done, f"states of {sorted(ids)}")

                heard_round({2, 3, 5} | ({4} if all_states else set()))
                # a round of every fake is out, and the later ones of 2, 3 and 5 came in: 4's
                # would have too, were it subscribed
                assert (4 in known()) == all_states

                where[4] = near
                moved = time.monotonic()
                heard_round({2, 3, 4, 5})
                print(f"UAV 4 heard {time.monotonic() - moved:.3f} s after its token moved near")

                where[3] = far
                if all_states:
                    heard_round({2, 3, 4, 5})
                    assert known() == {2, 3, 4, 5}
                else:
                    _wait(lambda: (round_of_states(), 3 not in known())[1], "UAV 3 forgotten out of reach")
                    heard_round({2, 4, 5})
                    assert 3 not in known()
        finally:
            for fake in fakes:
                fake.bus.close()
            loop.call_soon_threadsafe(host.stop)
            thread.join(60)
            loop.close()
        assert not thread.is_alive()
