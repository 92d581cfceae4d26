"""`groundstation plot DIR` on a small real recording: three simvehicles flying their offset
copies of one mission (uploaded with `mission upload`), recorded with `record`, with a bus."""

from __future__ import annotations

import asyncio
import json
import subprocess
import sys

import numpy as np
import pytest
from matplotlib import image
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from agent.maths.metrics import formation_error
from groundstation.recording import load_recording, on_grid
from groundstation.vehicle_link import CommandRefused, VehicleLink
from tests.groundstation.simvehicles import HOME, SimVehicles
from tests.groundstation.swarm_feed import OFFSETS, SWARM, Router, SwarmFeed

pytestmark = pytest.mark.e2e

ROUTE = f"""QGC WPL 110
0\t1\t0\t16\t0\t0\t0\t0\t{HOME[0]}\t{HOME[1]}\t{HOME[2]}\t1
1\t0\t3\t22\t0\t0\t0\t0\t0\t0\t10\t1
2\t0\t3\t178\t1\t8\t-1\t0\t0\t0\t0\t1
3\t0\t3\t16\t0\t0\t0\t0\t{HOME[0] + 0.0004}\t{HOME[1]}\t10\t1
4\t0\t3\t16\t0\t0\t0\t0\t{HOME[0] + 0.0004}\t{HOME[1] + 0.0004}\t10\t1
"""


def gs(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "groundstation.cli", *args], capture_output=True, text=True,
                          timeout=120)


async def _arm_and_start(url: str) -> None:
    async with VehicleLink(url) as link:
        await link.wait_heartbeat(10)
        for _ in range(60):  # a fresh vehicle refuses GUIDED until it has a position
            try:
                await link.command(mavlink2.MAV_CMD_DO_SET_MODE, 1, 4)
                break
            except CommandRefused:
                await asyncio.sleep(0.25)
        await link.command(mavlink2.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        await link.command(mavlink2.MAV_CMD_MISSION_START, 0, 0)


@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("flight")
    route = tmp / "route.waypoints"
    route.write_text(ROUTE)
    shape = tmp / "shape.json"
    shape.write_text(json.dumps([list(o) for o in OFFSETS]))
    out = tmp / "rec"
    router = Router()
    feed = SwarmFeed(router.endpoint)
    try:
        with SimVehicles(3, "ardupilot", speedup=5.0) as sv:
            urls = ",".join(sv.urls)
            up = gs("mission", "upload", str(route), "--vehicles", urls, "--formation", str(shape),
                    "--origin", ",".join(map(str, HOME)))
            assert up.returncode == 0, up.stderr
            rec = subprocess.Popen([sys.executable, "-m", "groundstation.cli", "record", "--out", str(out),
                                    "--vehicles", urls, "--duration", "8", "--zenoh", router.endpoint,
                                    "--swarm", SWARM, "--speedup", "5"], stderr=subprocess.PIPE, text=True)
            try:
                for line in rec.stderr:  # start flying once every vehicle is being recorded
                    if line.startswith("recording vehicle 3"):
                        break

                async def fly():
                    await asyncio.gather(*(_arm_and_start(u) for u in sv.urls))

                asyncio.run(fly())
                assert rec.wait(timeout=60) == 0
            finally:
                rec.kill()
                rec.wait()
                rec.stderr.close()
    finally:
        feed.close()
        router.close()
    return out


def test_plot_draws_every_figure_from_the_recording(recording, tmp_path):
    done = gs("plot", str(recording), "--out", str(tmp_path))
    assert done.returncode == 0, done.stderr
    names = {"trajectories", "velocities", "aggregation", "formation_error", "min_separation", "modes"}
    assert done.stdout.split() == [str(tmp_path / f"{n}.png") for n in
                                   ("trajectories", "velocities", "aggregation", "formation_error",
                                    "min_separation", "modes")]
    for name in names:
        pixels = image.imread(tmp_path / f"{name}.png")
        assert pixels.shape[0] > 200 and pixels.shape[1] > 400
        assert pixels[..., :3].std() > 0.02  # something is drawn, not a blank canvas


def test_the_recorded_flight_ends_in_the_formation(recording):
    """What the plots show is the flight: each vehicle flew its own copy, so the three end
    at the last waypoint in the uploaded formation, about 45 m north and 30 m east."""
    rec = load_recording(recording)
    g = on_grid(rec)
    end = g.pos_ned_m[-1]
    assert formation_error(end[:, :2], np.array(OFFSETS)) < 0.5
    assert np.allclose(end[:, :2].mean(axis=0) - np.mean(OFFSETS, axis=0), [44.5, 30.0], atol=2.0)
    assert np.allclose(end[:, 2], -10.0, atol=0.5)
    assert rec.swarm is not None and set(rec.swarm.modes) == {1, 2, 3}
    assert rec.manifest["speedup"] == 5.0  # the plots count simulated seconds
