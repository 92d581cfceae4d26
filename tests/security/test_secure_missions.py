"""Missions through the agents on the secured bus: the ground station's credentials reach every
UAV's vehicle through its agent; another agent's credentials reach none.

Real processes, all from one `keys init`: the router from its config, three signed
simvehicles, three swarm-agents with their own Zenoh configs and signing keys, and the
`groundstation mission` CLI with the ground station's config. What a vehicle holds is read
back over its own signed MAVLink link, not through the agents.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from agent.bus import keys
from agent.bus.payloads import MissionRequest, OriginSetting, encode
from agent.bus.session import SwarmBus
from agent.maths.shapes import make_shape
from agent.vehicle.mission import differences
from groundstation.missions import offset_copy, parse_mission
from tests.groundstation.test_mission_files import plan, simple
from tests.security.conftest import SWARM, VEHICLES
from tests.security.test_secure_flight import HOME, signed_swarm

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(300)]

IDS = list(range(1, VEHICLES + 1))
LAT, LON, ALT = HOME
ROUTE = [simple(1, 16, 3, [0, 0, 0, None, LAT + 0.0003, LON, 10]),
         simple(2, 16, 3, [0, 0, 0, None, LAT + 0.0003, LON + 0.0003, 10])]


@pytest.fixture
def secure_swarm(layout, router, tmp_path):
    with signed_swarm(layout, tmp_path) as vehicles:
        with SwarmBus(str(layout.groundstation_config), swarm=SWARM) as gs:
            # until agents report before an origin exists (issue 12), acknowledgements need one
            gs.publish(OriginSetting(lat_deg=LAT, lon_deg=LON, alt_m=ALT))
        yield vehicles


def gs_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "groundstation.cli", *args, "--swarm", SWARM],
                          capture_output=True, text=True, timeout=180)


def test_the_ground_station_uploads_through_every_agent_and_a_stolen_agent_credential_asks_nobody(
        layout, secure_swarm, tmp_path):
    path = tmp_path / "route.plan"
    text = json.dumps(plan(ROUTE, home=HOME))
    path.write_text(text)
    done = gs_cli("mission", "upload", str(path), "--formation", "line", "--spacing", "5",
                  "--zenoh", str(layout.groundstation_config))
    assert done.returncode == 0, done.stdout + done.stderr
    assert done.stdout.count("uploaded (2 items, verified)") == len(IDS)

    mission, offsets = parse_mission(text), make_shape("line", len(IDS), 5.0)
    for uav_id, vehicle in zip(IDS, secure_swarm):
        # read back over the vehicle's own signed link, not through its agent
        down = gs_cli("mission", "download", "--id", str(uav_id), "--vehicles", vehicle.url,
                      "--signing-key", str(layout.signing_key(uav_id)))
        assert down.returncode == 0, down.stderr
        want = list(offset_copy(mission, offsets[uav_id - 1], HOME).items)
        assert differences(want, list(parse_mission(down.stdout).items)) == [], uav_id

    # agent 1's credentials: its query to agent 2 goes nowhere, so UAV 2's mission stays
    with SwarmBus(str(layout.agent_config(1)), swarm=SWARM) as rogue:
        replies = list(rogue.session.get(keys.mission_key(SWARM, 2), timeout=3.0,
                                         payload=encode(MissionRequest(id=2, op="clear"))))
    assert replies == []
    down = gs_cli("mission", "download", "--id", "2", "--zenoh", str(layout.groundstation_config))
    assert down.returncode == 0, down.stderr
    assert differences(list(offset_copy(mission, offsets[1], HOME).items),
                       list(parse_mission(down.stdout).items)) == []
