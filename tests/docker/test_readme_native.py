"""The README's by-hand block on a native swarm (`groundstation up`, 3 UAVs on free ports, at
the speed the README's swarm runs): every command exits 0 as written, the intruder aimed at
the swarm is avoided and no two UAVs come within the collision distance. The same block runs
on the compose swarm in test_compose.py."""

from __future__ import annotations

import pytest

from agent.bus.session import SwarmBus
from groundstation.scenario import load_scenario
from tests.docker.readme_commands import Watch, check_flight, run_by_hand
from tests.faults.vehicle_watch import VehicleWatch
from tests.groundstation.test_mission_flight import LiveSwarm

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(900)]


def test_the_readme_by_hand_block_flies_a_native_swarm(tmp_path):
    swarm = LiveSwarm(tmp_path, speedup="1")  # `up` and the commands' defaults agree on 1
    bus = vehicles = None
    try:
        swarm.wait_ready(180)
        o = load_scenario("demo").origin  # `up`'s swarm frame
        vehicles = VehicleWatch(dict(enumerate(swarm.vehicle_urls, start=1)),
                                (o.lat_deg, o.lon_deg, o.alt_m), 1.0)
        bus = SwarmBus(swarm.zenoh, "default").open()
        watch = Watch(bus)
        records = run_by_hand(swarm.zenoh, swarm.vehicle_urls, watch, bus)
        check_flight(records, vehicles, watch)
    finally:
        if bus is not None:
            bus.close()
        if vehicles is not None:
            vehicles.close()
        swarm.close()
