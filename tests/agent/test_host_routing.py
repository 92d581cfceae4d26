"""agent.host hands each state to the co-hosted agents whose own interest wants it: the host's
interest against a stand-in bus (the region tokens, presence and subscription it is told of),
real agents with their interest fixed, states put in as the bus would deliver them."""

from __future__ import annotations

import asyncio

from agent.app import Agent, AgentOptions
from agent.bus.payloads import UavState
from agent.host import AgentHost, _Interest
from agent.interest import Hosted


class Bus:
    """What the host's interest asks of its bus: watchers to call back, its own tokens' cells."""

    def __init__(self, own_cells: dict) -> None:
        self.own_cells = own_cells

    def watch_presence(self, joined, left) -> None:
        self.joined = joined

    def watch_regions(self, on_change) -> None:
        self.on_region = on_change

    def region(self, uav_id: int):
        return self.own_cells.get(uav_id)


class States:
    ids = None

    def set_ids(self, ids) -> None:
        self.ids = frozenset(ids)


def _agent(uav_id: int, pos, neighbours=()) -> Agent:
    agent = Agent(AgentOptions(uav_id=uav_id, vehicle_url="udpout://127.0.0.1:9", zenoh="tcp/127.0.0.1:9",
                               swarm="routing"))
    agent.interest = lambda: Hosted(uav_id, pos, frozenset(neighbours), reach_m=10.0)
    return agent


def _state(uav_id: int, seq: int) -> UavState:
    return UavState(id=uav_id, seq=seq, stamp_s=1000.0 + seq, pos_ned_m=(0.0, 0.0, -5.0),
                    vel_ned_mps=(0.0, 0.0, 0.0), mode="hold", armed=True)


def test_each_state_goes_to_the_agents_that_want_it_and_a_failed_one_gets_none():
    # 1 in cell (0, 0), 2 far off in (40, 0) with far neighbour 5; 3 near 1, 4 near 2
    one, two = _agent(1, (0.0, 0.0, -5.0)), _agent(2, (1000.0, 0.0, -5.0), neighbours={5})
    host = AgentHost([one, two])
    bus, states = Bus({1: (0, 0), 2: (40, 0)}), States()

    def heard(agent) -> dict[int, int]:
        return {j: agent.table.newest(j).seq for j in agent.table.known_ids()}

    async def run() -> None:
        host._fed = list(host.agents)
        host._interest = interest = _Interest(host, bus, states)
        for j, cell in ((1, (0, 0)), (2, (40, 0)), (3, (0, 0)), (4, (40, 0)), (5, (80, 80))):
            bus.joined(j)
            bus.on_region(j, cell, True)
        host._on_state(_state(3, 0), 0.0)  # before the start: every agent takes every state
        assert heard(one) == heard(two) == {3: 0}

        interest.start()
        await asyncio.sleep(0)
        assert states.ids == {3, 4, 5}  # the process takes the union
        assert heard(two) == {}  # 3 is out of 2's own reach: forgotten
        for j in (3, 4, 5):
            host._on_state(_state(j, 1), 0.0)
        assert heard(one) == {3: 1} and heard(two) == {4: 1, 5: 1}

        bus.on_region(4, (0, 0), True)  # 4 flies to 1 (the new token first, then the old goes)
        bus.on_region(4, (40, 0), False)
        await asyncio.sleep(0)
        host._on_state(_state(4, 2), 0.0)
        assert heard(one) == {3: 1, 4: 2} and heard(two) == {5: 1}

        bus.on_region(4, (40, 0), True)  # and back: 1 forgets it, and 2 takes it again
        bus.on_region(4, (0, 0), False)
        await asyncio.sleep(0)
        host._on_state(_state(4, 3), 0.0)
        assert heard(one) == {3: 1} and heard(two) == {4: 3, 5: 1}

        host._fed.remove(two)  # 2 fails (as AgentHost._fly does): no state for it from now on
        interest.drop(two)
        host._on_state(_state(5, 4), 0.0)
        assert heard(two) == {4: 3, 5: 1}
        await asyncio.sleep(0)
        assert states.ids == {3}

    asyncio.run(run())
