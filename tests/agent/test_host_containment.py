"""One co-hosted agent's failure stays its own (agent.host), with a real Zenoh router, a real
simvehicle process and two agents hosted in this test's process on one session.

Both UAVs fly formation; then agent 2's flight task raises (its ``_fly`` replaced, for this
instance only, by one that raises: the test's stand-in for a bug). Agent 2 must put its
vehicle on hold and leave the swarm (its presence gone, as a process that ended), while agent
1, on the same session and loop, flies on; the host then ends with 1 once stopped.
"""

from __future__ import annotations

import asyncio
import subprocess
import threading
import time

import numpy as np
import pytest
import zenoh

from agent.app import Agent, AgentOptions
from agent.bus import zconfig
from agent.bus.payloads import (FlightSetting, FormationSetting, GainsSetting, OriginSetting,
                                TopologySetting, UavState)
from agent.bus.session import SwarmBus
from agent.host import AgentHost
from tests import processes
from tests.agent.swarm_harness import HOME, READY_TIMEOUT_S, _bin, _read_ready, free_tcp_port

pytestmark = pytest.mark.e2e

SPEEDUP = 2.5
ALT_M = 5.0
SWARM = "contained"


class States:
    def __init__(self) -> None:
        self.latest: dict[int, UavState] = {}
        self.cond = threading.Condition()

    def __call__(self, state: UavState, _recv_s: float) -> None:
        with self.cond:
            self.latest[state.id] = state
            self.cond.notify_all()

    def wait(self, pred, timeout_s: float, what: str) -> None:
        with self.cond:
            if not self.cond.wait_for(lambda: pred(self.latest), timeout_s):
                raise AssertionError(f"timed out waiting for {what}: "
                                     f"{ {i: (s.mode, s.flight_mode) for i, s in self.latest.items()} }")


@pytest.fixture
def vehicles(tmp_path):
    log = open(tmp_path / "simvehicle.log", "w")
    home = ",".join(repr(c) for c in HOME)
    proc = processes.popen([_bin("simvehicle"), "--count", "2", "--listen", "udpin://127.0.0.1:0",
                            f"--home={home}", "--speedup", str(SPEEDUP), "--seed", "3"],
                           stdout=subprocess.PIPE, stderr=log, text=True)
    log.close()
    try:
        found = _read_ready(proc, r"sysid=(\d+) url=(\S+)", 2, READY_TIMEOUT_S, "simvehicle")
        yield {int(m.group(1)): m.group(2) for m in found}
    finally:
        processes.stop(proc)
        proc.stdout.close()


def test_a_failed_agent_holds_its_vehicle_and_leaves_while_its_co_host_flies_on(vehicles):
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    with zenoh.open(zconfig.router_config([endpoint])):
        agents = {i: Agent(AgentOptions(uav_id=i, vehicle_url=url, zenoh=endpoint, swarm=SWARM,
                                        speedup=SPEEDUP)) for i, url in vehicles.items()}
        host = AgentHost([agents[1], agents[2]])
        loop = asyncio.new_event_loop()
        result: dict[str, int] = {}
        thread = threading.Thread(target=lambda: result.update(code=loop.run_until_complete(host.run())))
        thread.start()
        try:
            with SwarmBus(endpoint, SWARM) as bus:
                states = States()
                bus.on_states(states)
                watcher = bus.watch_presence()
                assert watcher.wait_present({1, 2}, READY_TIMEOUT_S)
                for setting in (OriginSetting(lat_deg=HOME[0], lon_deg=HOME[1], alt_m=HOME[2]),
                                TopologySetting(n=2, edges=[(1, 2)], name="pair"),
                                GainsSetting(k1=0.4, k2=0.39, sigma_s=0.5),
                                FormationSetting(offsets_ned_m=[[0.0, 0.0], [0.0, 6.0]], shape="line", alt_m=ALT_M)):
                    bus.publish(setting)
                states.wait(lambda st: all(i in st and st[i].revisions.get("formation") for i in (1, 2)), 60,
                            "both agents running the formation")
                bus.publish(FlightSetting(action="takeoff", alt_m=ALT_M))
                states.wait(lambda st: all(i in st and st[i].mode == "hold" and st[i].armed for i in (1, 2)),
                            120, "both UAVs hovering")
                bus.publish(FlightSetting(action="start"))
                states.wait(lambda st: all(st[i].mode == "formation" for i in (1, 2)), 60, "formation flight")

                async def bug(_cmd):
                    raise RuntimeError("injected by the test")

                loop.call_soon_threadsafe(setattr, agents[2], "_fly", bug)
                bus.publish(FlightSetting(action="land", ids=[2]))  # only agent 2 acts on it
                assert watcher.wait_absent({2}, 60), "agent 2 did not leave the swarm"
                left = time.time()
                # the co-hosted agent flies on: fresh formation states from the same session
                states.wait(lambda st: st[1].stamp_s > left + 3.0 and st[1].mode == "formation"
                            and st[1].healthy, 30, "agent 1 flying on")
                assert watcher.members() == frozenset({1})
                assert set(host.failed) == {2} and "injected by the test" in str(host.failed[2])
                held = agents[2].vehicle.state
                assert held.mode in ("LOITER", "BRAKE") and held.armed, held.mode
                assert not np.isnan(held.relative_alt_m) and held.relative_alt_m > ALT_M - 1.5
        finally:
            loop.call_soon_threadsafe(host.stop)
            thread.join(60)
            loop.close()
        assert not thread.is_alive() and result["code"] == 1
