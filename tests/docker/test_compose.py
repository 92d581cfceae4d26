"""The 11-UAV swarm in Docker, for real, as the README's Docker section has a user run it:
`OFFLINE=1 docker/build.sh` (a locally made base image and wheelhouse: no registry, no package
index; nothing untagged left), `docker compose up`, the ground station's summary, then the
host's `groundstation status` and the README's by-hand commands through the ports compose
publishes on loopback, and `down`. Skips, saying why, where no Docker engine runs
(.ci/docker-engine.sh starts one); slow: one image build and one compose run.
"""

from __future__ import annotations

import json
import os
import sys
import shutil
import socket
import subprocess
import uuid
from pathlib import Path

import pytest

from groundstation.scenario import load_scenario
from tests.docker.readme_commands import Watch, check_avoided, closest_approach, run_by_hand
from tests.faults.vehicle_watch import VehicleWatch

pytestmark = [pytest.mark.docker, pytest.mark.e2e, pytest.mark.timeout(1500)]

REPO = Path(__file__).resolve().parents[2]
DOCKER_DIR = REPO / "docker"
IMAGE = "swarm-stack:latest"  # what docker/compose.yaml runs
# Real time, as the README runs it. At speedup 2 (3.8 minutes of CI instead of 7) the 23
# containers on two cores fell behind: states used 204-211 ms after their slot (delta 100 ms),
# vehicle heartbeats lost for 2 s, and the by-hand block brought two vehicles within 0.05,
# 0.09 and 0.42 m in three runs on a quiet machine (the last on the code of 2026-12-21's
# stop 22, before the agents' interest); at 1, synchronous and 1.77 m apart.
SPEEDUP = "1"


def _engine_problem() -> str | None:
    if shutil.which("docker") is None:
        return "no docker client on PATH (.ci/docker-engine.sh installs one with an engine)"
    info = subprocess.run(["docker", "info"], capture_output=True, text=True)
    if info.returncode != 0:
        return ("no Docker engine answers `docker info` (start one with .ci/docker-engine.sh): "
                + (info.stderr.strip().splitlines() or ["?"])[-1])
    compose = subprocess.run(["docker", "compose", "version"], capture_output=True, text=True)
    if compose.returncode != 0:
        return "no `docker compose` (.ci/docker-engine.sh installs docker-compose and its shim)"
    return None


def sh(*argv: str, timeout_s: float, env: dict | None = None, cwd: Path = DOCKER_DIR):
    done = subprocess.run(list(argv), cwd=cwd, env={**os.environ, **(env or {})},
                          capture_output=True, text=True, timeout=timeout_s)
    assert done.returncode == 0, f"{' '.join(argv)} failed:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}"
    return done


@pytest.fixture(scope="module")
def engine():
    problem = _engine_problem()
    if problem:
        pytest.skip(problem)


@pytest.fixture(scope="module")
def image(engine):
    if shutil.which("debootstrap") is None:
        pytest.skip("no debootstrap to make a base image (.ci/docker-engine.sh installs it)")
    before = _untagged()
    # one build, offline, as the README has it: the compose services all run this image
    sh("./build.sh", env={"OFFLINE": "1"}, timeout_s=1500)
    # neither the build stage nor an image this build replaced is left untagged
    assert _untagged() <= before, "the build left an untagged image behind"
    return IMAGE


def _untagged() -> set[str]:
    return set(sh("docker", "images", "-q", "--no-trunc", "--filter", "dangling=true",
                  timeout_s=60).stdout.split())


def test_build_names_the_offline_path_when_the_base_cannot_be_pulled(engine):
    done = subprocess.run(["./build.sh"], cwd=DOCKER_DIR, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "BASE_IMAGE": "swarm-stack-no-registry.invalid/python:3.11"})
    assert done.returncode == 1
    assert "cannot pull the base image swarm-stack-no-registry.invalid/python:3.11" in done.stderr
    assert "OFFLINE=1 ./build.sh" in done.stderr  # as the user started it


def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_compose_flies_the_demo_and_the_readme_by_hand(image):
    from agent.bus.session import SwarmBus

    project = f"swarmtest{uuid.uuid4().hex[:8]}"
    # never the default ports (other swarms run on this machine): the published ones moved
    router_port = _free_port(socket.SOCK_STREAM)
    vehicle_ports = [_free_port(socket.SOCK_DGRAM) for _ in range(11)]
    env = {"SWARM_SPEEDUP": SPEEDUP, "COMPOSE_PROJECT_NAME": project,
           "SWARM_ROUTER_PORT": str(router_port),
           **{f"SWARM_VEHICLE_{i}_PORT": str(p) for i, p in enumerate(vehicle_ports, start=1)}}
    zenoh = f"tcp/127.0.0.1:{router_port}"
    vehicles = [f"udpout://127.0.0.1:{p}" for p in vehicle_ports]
    compose = ("docker", "compose", "-p", project)
    bus = vehicle_watch = None
    try:
        sh(*compose, "up", "-d", timeout_s=600, env=env)
        gs = f"{project}_groundstation_1"
        waited = sh("docker", "wait", gs, timeout_s=900)
        logs = subprocess.run(["docker", "logs", gs], capture_output=True, text=True, timeout=60)
        json_lines = [line for line in logs.stdout.splitlines() if line.startswith("{")]
        assert json_lines, f"no summary from the ground station:\n{logs.stdout}\n{logs.stderr[-5000:]}"
        summary = json.loads(json_lines[-1])
        ps = sh(*compose, "ps", "--services", "--filter", "status=running", timeout_s=60, env=env)
        running = set(ps.stdout.split())
        # the host's ground station reaches the swarm through the router published on loopback
        status = sh(sys.executable, "-m", "groundstation.cli", "status", "--json", "--zenoh", zenoh,
                    timeout_s=120)
        assert len(json.loads(status.stdout)["uavs"]) == 11, status.stdout
        # and the README's form for a host without the stack: a container on the swarm's network
        sh(*compose, "run", "--rm", "groundstation", "groundstation", "status", "--zenoh",
           "tcp/router:7447", timeout_s=300, env=env)
        o = load_scenario("demo").origin  # the compose swarm's frame
        vehicle_watch = VehicleWatch(dict(enumerate(vehicles, start=1)), (o.lat_deg, o.lon_deg, o.alt_m),
                                     float(SPEEDUP))
        bus = SwarmBus(zenoh, "default").open()
        watch = Watch(bus)
        records = run_by_hand(zenoh, vehicles, watch, bus, float(SPEEDUP))
        collision_m = summary["collision_distance_m"]
        by_hand_closest = closest_approach(records, vehicle_watch, watch, collision_m)
        agent_notes = ""
        if by_hand_closest[0] < collision_m:  # what the agents said, before `down` takes their logs
            agent_logs = sh(*compose, "logs", "--no-color", timeout_s=120, env=env).stdout
            agent_notes = "\n".join(line for line in agent_logs.splitlines() if "agent" in line.split("|")[0]
                                     and ("WARNING" in line or "ERROR" in line or "take the states" in line
                                          or "out of reach" in line))[-6000:]
    finally:
        if bus is not None:
            bus.close()
        if vehicle_watch is not None:
            vehicle_watch.close()
        subprocess.run([*compose, "down", "--volumes", "--remove-orphans", "--timeout", "5"],
                       cwd=DOCKER_DIR, env={**os.environ, **env}, capture_output=True,
                       timeout=300)
    # all the swarm's services were still up when the flight ended (none crash-looped away)
    assert {f"vehicle-{i}" for i in range(1, 12)} <= running
    assert {f"agent-{i}" for i in range(1, 12)} <= running and "router" in running
    assert summary["vehicles"] == 11 and summary["speedup"] == float(SPEEDUP)
    assert summary["formed"] and summary["formation_time_s"] > 0
    assert summary["intruder_avoided"] and summary["reformed"] and summary["landed"]
    assert summary["collisions"] == 0
    assert summary["min_separation_m"] >= summary["collision_distance_m"]
    assert summary["min_intruder_distance_m"] >= summary["collision_distance_m"]
    assert summary["run_dir"].startswith("/runs/")
    # Every claim of the flight holds (above); whether the agents kept the synchronous step's
    # time is the machine's load (23 containers on two cores: states used 352 ms after their
    # slot, delta 200 ms, in one run beside another engineer's tests), said by `ok` and the
    # exit status, measured by bench/bench_demo_runs.py --compose, not asserted here.
    timing = summary["agent_timing"]
    print(f"compose demo timing: synchronous {timing['synchronous']} {timing['not_synchronous']}, "
          f"age at use p99 {timing['worst_age_p99_s']} s, delta {timing['delta_s']} s")
    assert summary["ok"] == timing["synchronous"] and (timing["synchronous"] or timing["not_synchronous"])
    assert waited.stdout.strip() == ("0" if summary["ok"] else "1"), (
        f"ground station exited {waited.stdout}: {summary}\n{logs.stderr[-5000:]}")
    # The by-hand flight on these 11 UAVs, by the vehicles' own positions: before the safety
    # shield (issue 14) the avoidance (17) let two UAVs close to 0.2-0.7 m in 4 of 5 runs of
    # this block; with it no pair may come within the collision distance.
    print(f"by-hand block on compose: {by_hand_closest[1]}")
    assert by_hand_closest[0] >= collision_m, f"{by_hand_closest[1]}\n{agent_notes}"
    check_avoided(records)
    left = subprocess.run(["docker", "ps", "-q", "--filter", f"label=com.docker.compose.project={project}"],
                          capture_output=True, text=True)
    assert left.stdout.strip() == "", "compose down left containers running"
