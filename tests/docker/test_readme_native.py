"""The README's by-hand block on a native swarm (`groundstation up`, 3 UAVs on free ports, at
the speed the README's swarm runs): every command exits 0 as written, the intruder aimed at
the swarm is avoided and no two UAVs come within the collision distance. The same block runs
on the compose swarm in test_compose.py."""

from __future__ import annotations

import pytest

from agent.bus.session import SwarmBus
from tests.docker.readme_commands import Watch, check_flight, run_by_hand
from tests.groundstation.test_mission_flight import LiveSwarm

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(900)]


def test_the_readme_by_hand_block_flies_a_native_swarm(tmp_path):
    swarm = LiveSwarm(tmp_path, speedup="1")  # `up` and the commands' defaults agree on 1
    bus = None
    try:
        swarm.wait_ready(180)
        bus = SwarmBus(swarm.zenoh, "default").open()
        watch = Watch(bus)
        records = run_by_hand(swarm.zenoh, swarm.vehicle_urls, watch, bus)
    finally:
        if bus is not None:
            bus.close()
        swarm.close()
    check_flight(records, watch)
