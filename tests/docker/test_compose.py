"""The 11-UAV swarm in Docker, for real: build the image from a locally made base image and
wheelhouse (no registry, no package index), `docker compose up`, read the ground station's
summary, `down`. Skips, saying why, where no Docker engine runs (.ci/docker-engine.sh starts
one); slow: one image build and one compose run.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import uuid
from pathlib import Path

import pytest

pytestmark = [pytest.mark.docker, pytest.mark.e2e, pytest.mark.timeout(1500)]

REPO = Path(__file__).resolve().parents[2]
DOCKER_DIR = REPO / "docker"
BASE_IMAGE = "swarm-stack-base:bookworm"
IMAGE = "swarm-stack:latest"  # what docker/compose.yaml runs
# What `docker compose up` runs by default (SWARM_SPEEDUP unset): the claims are tested as a
# user meets them, with the most slack for 23 containers on two cores.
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
def image():
    problem = _engine_problem()
    if problem:
        pytest.skip(problem)
    if shutil.which("debootstrap") is None:
        pytest.skip("no debootstrap to make a base image (.ci/docker-engine.sh installs it)")
    sh(str(DOCKER_DIR / "make-base-image.sh"), BASE_IMAGE, timeout_s=600)
    sh(str(DOCKER_DIR / "make-wheelhouse.sh"), timeout_s=600)
    # one build, offline: the compose services all run this image
    sh("docker", "build", "--build-arg", f"BASE_IMAGE={BASE_IMAGE}", "--build-arg", "OFFLINE=1",
       "-t", IMAGE, ".", timeout_s=900)
    return IMAGE


def test_compose_flies_the_demo(image):
    project = f"swarmtest{uuid.uuid4().hex[:8]}"
    env = {"SWARM_SPEEDUP": SPEEDUP, "COMPOSE_PROJECT_NAME": project}
    compose = ("docker", "compose", "-p", project)
    try:
        sh(*compose, "up", "-d", "--no-build", timeout_s=600, env=env)
        gs = f"{project}_groundstation_1"
        waited = sh("docker", "wait", gs, timeout_s=900)
        logs = subprocess.run(["docker", "logs", gs], capture_output=True, text=True, timeout=60)
        json_lines = [line for line in logs.stdout.splitlines() if line.startswith("{")]
        assert json_lines, f"no summary from the ground station:\n{logs.stdout}\n{logs.stderr[-5000:]}"
        summary = json.loads(json_lines[-1])
        assert waited.stdout.strip() == "0", (
            f"ground station exited {waited.stdout}: {summary}\n{logs.stderr[-5000:]}")
        ps = sh(*compose, "ps", "--services", "--filter", "status=running", timeout_s=60, env=env)
        running = set(ps.stdout.split())
    finally:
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
    assert summary["ok"]
    left = subprocess.run(["docker", "ps", "-q", "--filter", f"label=com.docker.compose.project={project}"],
                          capture_output=True, text=True)
    assert left.stdout.strip() == "", "compose down left containers running"
