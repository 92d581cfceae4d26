"""Missions through the swarm: a hand-built swarm (router, one simvehicle process with three
vehicles, one swarm-agent each, no `up`; ArduPilot-flavoured, then PX4-flavoured), and
`groundstation mission ... --zenoh` with no vehicle list, so each agent carries the mission
protocol to its own vehicle.

What the vehicles hold is read back with MAVSDK over their own MAVLink ports: an independent
implementation of the mission protocol, not the code under test.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh

from agent.bus import keys
from agent.bus.payloads import FlightSetting, MissionReply, MissionRequest, decode, encode
from agent.maths.shapes import make_shape
from agent.vehicle.mission import differences
from groundstation.missions import offset_copy, parse_mission
from tests import processes
from tests.agent.swarm_harness import HOME, Swarm, _read_ready
from tests.groundstation.test_mission_files import plan, simple
from tests.groundstation.test_mission_upload import flown

pytestmark = pytest.mark.e2e

N = 3
SPEEDUP = 4.0
CLI_TIMEOUT_S = 180
LAT, LON, ALT = HOME
# the formation centre's route: take off, two waypoints north and north-east of home
ROUTE = [
    simple(1, 22, 3, [0, 0, 0, None, LAT, LON, 10]),
    simple(2, 16, 3, [0, 0, 0, None, LAT + 0.0004, LON, 10]),
    simple(3, 178, 2, [1, 3, -1, 0, 0, 0, 0]),
    simple(4, 16, 3, [0, 0, 0, None, LAT + 0.0004, LON + 0.0005, 12]),
]
SPACING_M = 6.0


@pytest.fixture(scope="module", params=["ardupilot", "px4"])
def swarm(request, tmp_path_factory):
    s = Swarm(N, tmp_path_factory.mktemp("mission-bus"), speedup=SPEEDUP, name="missions",
              autopilot=request.param)
    try:
        s.start()
        # until agents report before an origin exists (issue 12), acknowledgements need one
        s.set_origin()
        s.wait_for(lambda states, _stats: len(states) == N, 120, "every UAV's state")
        yield s
    finally:
        s.stop()


def gs(swarm: Swarm, *args: str) -> subprocess.CompletedProcess:
    return swarm.groundstation(*args, timeout_s=CLI_TIMEOUT_S)


def held(swarm: Swarm) -> dict:
    """UAV id -> the items its vehicle flies, downloaded by MAVSDK (ArduPilot: home first)."""
    return flown([swarm.urls[i] for i in sorted(swarm.urls)],
                 set(swarm.urls) if swarm.autopilot == "ardupilot" else set())


def expected(text: str) -> dict:
    mission = parse_mission(text)
    offsets = make_shape("line", N, SPACING_M)
    return {i: list(offset_copy(mission, offsets[i - 1], HOME).items) for i in range(1, N + 1)}


def test_upload_without_a_vehicle_list_goes_through_every_agent(swarm, tmp_path):
    text = json.dumps(plan(ROUTE, home=HOME))
    path = tmp_path / "route.plan"
    path.write_text(text)
    done = gs(swarm, "mission", "upload", str(path), "--formation", "line", "--spacing", str(SPACING_M))
    assert done.returncode == 0, done.stdout + done.stderr
    for uav_id in range(1, N + 1):
        assert f"vehicle {uav_id} through agent {uav_id}: uploaded (4 items, verified)" in done.stdout
    assert "route: 3 waypoints at 3 m/s; running on 3/3 UAVs" in done.stdout

    want, got = expected(text), held(swarm)
    for uav_id in range(1, N + 1):
        assert differences(want[uav_id], got[uav_id]) == [], uav_id
    assert len({tuple(it.y for it in got[i]) for i in got}) == N  # each its own offset copy

    # the download comes through the agent too, as a file that loads to the same items
    down = gs(swarm, "mission", "download", "--id", "2")
    assert down.returncode == 0, down.stderr
    assert differences(want[2], list(parse_mission(down.stdout).items)) == []


def test_a_broken_mission_file_exits_2_and_changes_nothing(swarm, tmp_path):
    before = held(swarm)
    path = tmp_path / "broken.plan"
    path.write_text(json.dumps(plan([simple(1, 16, 3, [0, 0, 0, None, 95.0, LON, 10])], home=HOME)))
    done = gs(swarm, "mission", "upload", str(path), "--formation", "line")
    assert done.returncode == 2, done.stdout + done.stderr
    assert "latitude 95.0 out of range" in done.stderr
    after = held(swarm)
    assert all(differences(before[i], after[i]) == [] for i in before)


def test_clear_through_the_agents_empties_every_vehicle(swarm, tmp_path):
    path = tmp_path / "route.plan"
    path.write_text(json.dumps(plan(ROUTE, home=HOME)))
    assert gs(swarm, "mission", "upload", str(path), "--formation", "line").returncode == 0
    assert all(held(swarm).values())
    done = gs(swarm, "mission", "clear")
    assert done.returncode == 0, done.stdout + done.stderr
    assert done.stdout.count("mission cleared (verified)") == N
    assert held(swarm) == {i: [] for i in range(1, N + 1)}


def _query(session: zenoh.Session, key: str, payload: bytes | None) -> list:
    return list(session.get(key, payload=payload, timeout=30.0))


def test_hostile_mission_queries_are_refused_and_counted_while_the_uav_flies(swarm):
    swarm.publish(FlightSetting(action="takeoff", alt_m=5.0))
    swarm.wait_for(lambda st, _: all(st[i].armed and -st[i].pos_ned_m[2] > 4.0 for i in range(1, N + 1)),
                   120, "every UAV at altitude")
    stats_before = swarm.wait_for(lambda _st, stats: stats.get(1), 30, "UAV 1's stats")
    seq_before = swarm.latest[1].seq
    key = keys.mission_key(swarm.name, 1)
    good_item = {"frame": 3, "command": 16, "param1": 0.0, "param2": 0.0, "param3": 0.0, "param4": None,
                 "x": 1, "y": 1, "z": 10.0, "autocontinue": 1}

    def request(**fields) -> bytes:
        return json.dumps({"v": 1, "type": "mission_request", "sender": "rogue", "id": 1, **fields}).encode()

    hostile = [
        None,  # no request at all
        b"\xff\xfe not json",
        b'{"v": 1, "type": "mission_request", "id": 1, "op": "clear", "op": "upload"}',  # duplicate name
        request(op="format"),  # not an operation
        request(op="upload"),  # an upload of nothing
        request(op="upload", items=[{**good_item, "z": "NaN"}]),
        request(op="upload", items=[{**good_item, "x": 2**40}]),  # not an int32 latitude
        request(op="upload", items=[good_item] * 1001),  # more items than the bus carries
        request(op="clear", id=2),  # for another UAV, on UAV 1's key
        b"{" * 300_000,  # over the size limit
    ]
    for payload in hostile:
        replies = _query(swarm.bus.session, key, payload)
        assert len(replies) == 1 and replies[0].err is not None, payload and payload[:80]
        assert replies[0].err.payload.to_bytes().startswith(b"refused: ")
    # a well-formed request still works afterwards: nothing was left half done or busy
    replies = _query(swarm.bus.session, key, encode(MissionRequest(id=1, op="download")))
    answer = decode(key, replies[0].ok.payload, MissionReply)
    assert answer.ok and answer.op == "download"

    # stats made after the last reply: the newest ones at the start may be most of a second
    # old, and the first after them made while the queries were still being answered
    answered_s = time.time()
    stats = swarm.wait_for(lambda _st, s: s[1] if s[1].stamp_s > answered_s else None, 30,
                           "UAV 1's stats made after its last reply")
    assert stats.bad_payloads - stats_before.bad_payloads == len(hostile)
    assert swarm.agents[1].poll() is None
    # it kept flying: fresh states at altitude, its control loop on time
    swarm.wait_for(lambda st, _: st[1].seq > seq_before + 20 and -st[1].pos_ned_m[2] > 4.0 and st[1].armed,
                   30, "UAV 1 still flying")
    swarm.publish(FlightSetting(action="land"))


def test_an_agent_without_its_vehicle_fails_the_upload_naming_it_and_nothing_changes(swarm, tmp_path):
    """UAV 4's agent is on the bus, its vehicle is not there: exit 1, every vehicle keeps its
    mission (all or nothing)."""
    before = held(swarm)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        nobody = f"udpout://127.0.0.1:{s.getsockname()[1]}"
    with open(tmp_path / "agent-4.log", "w") as log:
        agent = subprocess.Popen([str(Path(sys.executable).with_name("swarm-agent")), "--id", "4", "--vehicle", nobody,
                                  "--zenoh", swarm.endpoint, "--swarm", swarm.name, "--speedup", str(SPEEDUP)],
                                 stdout=subprocess.PIPE, stderr=log, text=True)
    try:
        _read_ready(agent, r"swarm-agent 4 ready", 1, 120, "agent 4")
        path = tmp_path / "route.plan"
        path.write_text(json.dumps(plan(ROUTE, home=HOME)))
        done = gs(swarm, "mission", "upload", str(path), "--formation", "line", "--attempts", "1")
        assert done.returncode == 1, done.stdout + done.stderr
        assert "vehicle 4 through agent 4: kept old mission: UAV 4: its vehicle is not connected" in done.stdout
        assert "mission: not uploaded to UAV(s) 1, 2, 3, 4" in done.stdout
        assert "route:" not in done.stdout  # the agents' route is left as it was too
    finally:
        processes.stop(agent)
        agent.stdout.close()
    after = held(swarm)
    assert all(differences(before[i], after[i]) == [] for i in before)


def test_a_flood_of_requests_is_each_answered_done_or_busy_and_the_agent_lives(swarm):
    key = keys.mission_key(swarm.name, 2)
    finished = threading.Semaphore(0)
    answers: list = []

    def on_reply(reply) -> None:
        answers.append(reply)

    floods = 40
    for _ in range(floods):
        swarm.bus.session.get(key, zenoh.handlers.Callback(on_reply, finished.release),
                              payload=encode(MissionRequest(id=2, op="download")), timeout=60.0)
    for _ in range(floods):
        assert finished.acquire(timeout=90)
    assert len(answers) == floods  # every query answered, none left waiting
    replies = [decode(key, a.ok.payload, MissionReply) for a in answers]
    done = [r for r in replies if r.ok]
    assert done and all(r.op == "download" for r in done)
    assert all(r.error.startswith("busy: ") and r.transient for r in replies if not r.ok)
    assert swarm.agents[2].poll() is None
