"""A secure swarm in flight shrugs off a rogue holding a stolen agent credential.

Real processes, all from one `keys init`: the router from its config, three signed simvehicles
(one key each), three swarm-agents with their own Zenoh configs and signing keys. The ground
station (a `SwarmBus` with its config) flies them into a V. Agent 1's credentials then forge a
`land` for everybody, a line formation and an intruder in the middle of the V, each with the
newest revision. Over the next control steps of every agent the flight is unchanged: same
settings revisions, formation mode, altitude, V; no agent even saw a forged payload. The
ground station's own next formation is then flown, so the channel is not simply shut.
"""

from __future__ import annotations

import contextlib
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from agent.bus.payloads import (FlightSetting, FormationSetting, GainsSetting, OriginSetting,
                                TopologySetting, UavState, UavStats)
from agent.bus.session import SwarmBus
from agent.maths import metrics
from agent.maths.geodesy import ned_to_global
from tests import processes
from tests.security.bus_clients import Witness, forge, intruder
from tests.security.conftest import SWARM, VEHICLES
from tests.security.mav_clients import MavClient, SimVehicleProcess, is_armed, vehicle_heartbeat

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(300)]

IDS = list(range(1, VEHICLES + 1))
HOME = (-35.363261, 149.165230, 584.0)
SPEEDUP = 3.0
SIGMA_S = 0.5
ALT_M = 10.0
V3 = np.array([[0.0, 0.0], [-6.0, -6.0], [-6.0, 6.0]])
WIDE_V3 = 1.5 * V3
FORMED_M = 0.5
STEPS_WATCHED = 20  # control steps of every agent after the forgeries
FORGED_REVISION = 2**62


class SwarmView:
    """The ground station's view: newest state and stats of each UAV, waited on."""

    def __init__(self, bus: SwarmBus) -> None:
        self._cond = threading.Condition()
        self.latest: dict[int, UavState] = {}
        self.stats: dict[int, UavStats] = {}
        self.history: list[UavState] = []
        bus.on_states(self._on_state)
        bus.on_stats(self._on_stats)

    def _on_state(self, state: UavState, _recv_s: float) -> None:
        if state.pos_ned_m is None:  # before its origin: the flight is measured in the swarm frame
            return
        with self._cond:
            self.latest[state.id] = state
            self.history.append(state)
            self._cond.notify_all()

    def _on_stats(self, stats: UavStats, _recv_s: float) -> None:
        with self._cond:
            self.stats[stats.id] = stats
            self._cond.notify_all()

    def wait_for(self, predicate, timeout_s: float, what: str):
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while not (value := predicate(dict(self.latest))):
                left = deadline - time.monotonic()
                if left <= 0:
                    summary = {i: (s.mode, np.round(s.pos_ned_m, 1).tolist()) for i, s in self.latest.items()}
                    raise AssertionError(f"timed out waiting for {what}; latest: {summary}")
                self._cond.wait(min(left, 0.5))
            return value

    def formation_error(self, offsets) -> float:
        with self._cond:
            pos = np.array([self.latest[i].pos_ned_m[:2] for i in IDS])
        return metrics.formation_error(pos, offsets)

    def wait_formed(self, offsets, what: str) -> None:
        self.wait_for(lambda st: len(st) == len(IDS) and all(s.mode == "formation" for s in st.values())
                      and self.formation_error(offsets) < FORMED_M, 180 / SPEEDUP + 60, what)

    def wait_running(self, setting) -> None:
        self.wait_for(lambda st: len(st) == len(IDS) and all(
            s.revisions.get(setting.KIND) == setting.revision for s in st.values()),
            60, f"every agent running {setting.KIND} {setting.revision}")


def _spawn_agent(layout, uav_id: int, url: str, log) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "agent.cli", "--id", str(uav_id), "--vehicle", url,
         "--zenoh", str(layout.agent_config(uav_id)), "--signing-key", str(layout.signing_key(uav_id)),
         "--swarm", SWARM, "--speedup", str(SPEEDUP)],
        stdout=subprocess.PIPE, stderr=log, text=True)


def _wait_line(proc: subprocess.Popen, text: str, timeout_s: float) -> None:
    done, seen = threading.Event(), []

    def read() -> None:  # until the line, or the end of the output (the process died)
        seen.append(any(text in line for line in proc.stdout))
        done.set()

    threading.Thread(target=read, daemon=True).start()
    done.wait(timeout_s)
    assert seen == [True], f"no {text!r} within {timeout_s} s (rc={proc.poll()})"


@contextlib.contextmanager
def signed_swarm(layout, tmp_path):
    """Three signed simvehicles 5 m apart east of HOME and their agents, all ready; the
    vehicles (in UAV id order). Every process is stopped by its handle on leaving."""
    vehicles, agents = [], []
    try:
        for uav_id in IDS:
            home = ned_to_global(np.array([0.0, 5.0 * (uav_id - 1), 0.0]), HOME)
            vehicles.append(SimVehicleProcess(
                "--sysid", str(uav_id), f"--home={home[0]:.8f},{home[1]:.8f},{HOME[2]}",
                "--speedup", str(SPEEDUP), "--signing-key", str(layout.signing_key(uav_id)),
                "--seed", str(uav_id)))
        with open(tmp_path / "agents.log", "w") as log:
            agents = [_spawn_agent(layout, i, v.url, log) for i, v in zip(IDS, vehicles)]
        for proc in agents:
            _wait_line(proc, "ready", 120)
        yield vehicles
    finally:
        for proc in agents:
            proc.terminate()
        for proc in agents:
            processes.stop(proc, timeout_s=30)
            proc.stdout.close()
        for vehicle in vehicles:
            vehicle.stop()


@pytest.fixture
def flying_swarm(layout, router, tmp_path):
    with signed_swarm(layout, tmp_path):
        with SwarmBus(str(layout.groundstation_config), swarm=SWARM) as gs:
            view = SwarmView(gs)
            gs.publish(OriginSetting(lat_deg=HOME[0], lon_deg=HOME[1], alt_m=HOME[2]))
            gs.publish(TopologySetting(n=len(IDS), edges=((1, 2), (1, 3), (2, 3)), name="complete"))
            gs.publish(GainsSetting(k1=0.4, k2=0.39, sigma_s=SIGMA_S))
            formation = FormationSetting(offsets_ned_m=WIDE_V3, shape="v", alt_m=ALT_M)
            gs.publish(formation)
            view.wait_running(formation)
            gs.publish(FlightSetting(action="takeoff", alt_m=ALT_M))
            view.wait_for(lambda st: len(st) == len(IDS) and all(
                s.mode == "hold" and abs(s.pos_ned_m[2] + ALT_M) < 0.5 for s in st.values()),
                120 / SPEEDUP + 60, "every UAV hovering at the takeoff altitude")
            gs.publish(FlightSetting(action="start"))
            view.wait_formed(WIDE_V3, "the wide V")
            yield gs, view, formation


def test_a_stolen_agent_credential_cannot_change_the_flight(layout, flying_swarm):
    gs, view, formation = flying_swarm
    witness = Witness(gs)
    before = {i: dict(s.revisions) for i, s in view.latest.items()}
    rejected_before = {i: view.stats[i].rejected_settings for i in IDS if i in view.stats}
    with SwarmBus(str(layout.agent_config(1)), swarm=SWARM) as rogue:
        forged = [FlightSetting(action="land", revision=FORGED_REVISION),
                  FormationSetting(offsets_ned_m=((0.0, 0.0), (0.0, 5.0), (0.0, 10.0)),
                                   shape="line", revision=FORGED_REVISION),
                  intruder("hawk", north_m=-4.0)]
        for obj in forged:
            forge(rogue, obj)
        # The sentinel goes on agent 1's stats key, which only the ground station reads.
        forge(rogue, sentinel := UavStats(id=1, stamp_s=time.time(), period_s=SIGMA_S))
        assert witness.wait_saw(sentinel, SWARM)
    assert not any(witness.saw(obj, SWARM) for obj in forged)

    start_seq = {i: view.latest[i].seq for i in IDS}
    view.wait_for(lambda st: all(st[i].seq >= start_seq[i] + STEPS_WATCHED for i in IDS),
                  STEPS_WATCHED * SIGMA_S / SPEEDUP + 60, "every agent's next control steps")
    watched = [s for s in view.history if s.seq > start_seq[s.id]]
    assert {s.id for s in watched} == set(IDS)
    modes = {(s.id, s.mode) for s in watched}
    assert all(mode == "formation" for _, mode in modes), modes
    assert all(abs(s.pos_ned_m[2] + ALT_M) < 1.0 for s in watched)
    assert all(s.revisions == before[s.id] for s in watched)
    assert view.formation_error(WIDE_V3) < FORMED_M
    view.wait_for(lambda _st: all(i in view.stats and view.stats[i].stamp_s > sentinel.stamp_s
                                  for i in IDS), 30, "every agent's own stats after the forgeries")
    assert all(view.stats[i].bad_payloads == 0 for i in IDS)
    assert {i: view.stats[i].rejected_settings for i in rejected_before} == rejected_before

    # The control: the ground station's own next setting is flown.
    narrow = FormationSetting(offsets_ned_m=V3, shape="v", alt_m=ALT_M)
    gs.publish(narrow)
    view.wait_running(narrow)
    view.wait_formed(V3, "the ground station's narrower V")


def test_an_agent_with_the_wrong_signing_key_never_flies_its_vehicle(layout, router, tmp_path):
    # Vehicle 1 signs with uav-1's key; its agent is given uav-2's. A client with the right
    # key watches the vehicle while the ground station orders a takeoff. (The test above is
    # the control: with the right keys the same agents fly.)
    vehicle = SimVehicleProcess("--sysid", "1", f"--home={HOME[0]},{HOME[1]},{HOME[2]}",
                                "--speedup", str(SPEEDUP), "--signing-key", str(layout.signing_key(1)))
    observer = MavClient(vehicle.port, layout.signing_key(1).read_bytes())
    log = open(tmp_path / "agent.log", "w")
    agent = subprocess.Popen(
        [sys.executable, "-m", "agent.cli", "--id", "1", "--vehicle", vehicle.url,
         "--zenoh", str(layout.agent_config(1)), "--signing-key", str(layout.signing_key(2)),
         "--swarm", SWARM, "--speedup", str(SPEEDUP)], stdout=subprocess.PIPE, stderr=log, text=True)
    try:
        _wait_line(agent, "ready", 120)
        with SwarmBus(str(layout.groundstation_config), swarm=SWARM) as gs:
            view = SwarmView(gs)
            gs.publish(OriginSetting(lat_deg=HOME[0], lon_deg=HOME[1], alt_m=HOME[2]))
            gs.publish(FlightSetting(action="takeoff", alt_m=ALT_M, ids=(1,)))
            ordered_s = time.time()
            # Stats come once a second; the agent retries its vehicle every few seconds.
            view.wait_for(lambda _st: 1 in view.stats and view.stats[1].stamp_s > ordered_s + 8,
                          60, "eight seconds of the agent's stats after the takeoff order")
            assert view.stats[1].vehicle_link_up is False
            heartbeat = observer.wait_for(vehicle_heartbeat)
            assert heartbeat is not None and not is_armed(heartbeat)
        assert "not reachable" in (tmp_path / "agent.log").read_text()
    finally:
        processes.stop(agent, timeout_s=30)
        agent.stdout.close()
        log.close()
        observer.close()
        vehicle.stop()
