"""An agent's view of states without a swarm-frame position, and the estimator flags."""

from __future__ import annotations

import asyncio

import pytest

from agent.app import Agent, AgentOptions
from agent.bus.payloads import UavState
from agent.vehicle.state import estimator_position_ok


def test_a_state_without_a_swarm_frame_position_is_no_formation_neighbour():
    async def main():
        agent = Agent(AgentOptions(uav_id=1, vehicle_url="udpout://127.0.0.1:9", zenoh="", swarm="t"))
        agent.on_state(UavState(id=2, seq=0, stamp_s=1.0, vel_ned_mps=(0, 0, 0)), 1.0)
        assert agent.table.known_ids() == []
        agent.on_state(UavState(id=2, seq=1, stamp_s=2.0, pos_ned_m=(0, 0, -5), vel_ned_mps=(0, 0, 0)), 2.0)
        assert agent.table.known_ids() == [2]
    asyncio.run(main())


@pytest.mark.parametrize("flags, ready", [
    (0, False),
    (1 | 2 | 4 | 8 | 16 | 32 | 64 | 256 | 512, True),  # ArduPilot with a 3-D fix (simvehicle's)
    (1, False),  # attitude only: no GPS yet
    (16 | 128, False),  # constant-position mode: not using GPS
    (16 | 1024, False),  # ArduPilot: uninitialised; PX4: GPS glitch
    (1 | 2 | 16, True),
])
def test_estimator_position_ok(flags, ready):
    assert estimator_position_ok(flags) is ready
