"""`groundstation takeoff`'s wait for the climb (groundstation.commands.flight.wait_climbed),
as pure logic over a scripted sequence of the UAVs' states; the real swarm's side is in
tests/agent/test_hand_built_swarm.py."""

from __future__ import annotations

from agent.bus.payloads import FlightSetting, UavState
from groundstation.commands.flight import wait_climbed
from groundstation.swarm_control import Applied

ALT_M = 10.0


def state(uav_id: int, mode: str, alt_m: float, armed: bool = True) -> UavState:
    return UavState(id=uav_id, seq=0, stamp_s=1.0, vel_ned_mps=(0.0, 0.0, 0.0), mode=mode,
                    armed=armed, relative_alt_m=alt_m, flight_mode="GUIDED")


class ScriptedSwarm:
    """States as they would arrive: ``wait_until`` reads each snapshot in turn."""

    def __init__(self, snapshots: list[dict[int, UavState]]) -> None:
        self.snapshots = snapshots
        self.states: dict[int, UavState] = {}

    def wait_until(self, predicate, timeout_s: float) -> bool:
        for snapshot in self.snapshots:
            self.states = snapshot
            if predicate(snapshot):
                return True
        return False


def applied(ids=(1, 2, 3)) -> Applied:
    members = frozenset(ids)
    return Applied(FlightSetting(action="takeoff", alt_m=ALT_M), members, members)


def test_every_uav_up_or_flying_formation_is_no_line():
    swarm = ScriptedSwarm([
        {1: state(1, "land", 3.0), 2: state(2, "formation", 20.0), 3: state(3, "idle", 0.0, armed=False)},
        {1: state(1, "takeoff", 6.0), 2: state(2, "formation", 20.0), 3: state(3, "takeoff", 2.0)},
        {1: state(1, "hold", 9.6), 2: state(2, "avoid", 20.0), 3: state(3, "takeoff", 9.2)},
    ])
    assert wait_climbed(swarm, applied(), timeout_s=5.0) == []


def test_a_uav_whose_agent_gave_the_takeoff_up_is_named_at_once():
    swarm = ScriptedSwarm([
        {1: state(1, "takeoff", 1.0), 2: state(2, "takeoff", 1.0), 3: state(3, "takeoff", 1.0)},
        {1: state(1, "hold", 0.8), 2: state(2, "takeoff", 5.0), 3: state(3, "hold", 10.2)},
        {1: state(1, "hold", 0.8), 2: state(2, "hold", 10.1), 3: state(3, "hold", 10.2)},
    ])
    lines = wait_climbed(swarm, applied(), timeout_s=5.0)
    assert len(lines) == 1 and lines[0].startswith("takeoff: UAV 1 gave the takeoff up (wanted 10 m)")
    assert "mode hold (autopilot GUIDED), armed, 0.8 m above home" in lines[0]


def test_a_stale_hold_below_the_altitude_is_waited_on_not_failed():
    # the agent's old mode before it starts the takeoff, then the timeout with it still low
    swarm = ScriptedSwarm([{1: state(1, "hold", 0.8)}, {1: state(1, "hold", 0.8)}])
    lines = wait_climbed(swarm, applied((1,)), timeout_s=3.0)
    assert lines == ["takeoff: UAV 1 not up after 3 s (wanted 10 m): mode hold (autopilot GUIDED), "
                     "armed, 0.8 m above home; its agent's log says why"]


def test_a_disarmed_uav_at_the_altitude_is_not_up_and_a_silent_one_says_so():
    swarm = ScriptedSwarm([{1: state(1, "idle", 10.0, armed=False)}])
    lines = wait_climbed(swarm, applied((1, 2)), timeout_s=1.0)
    assert [line.split(":")[1] for line in lines] == [" UAV 1 not up after 1 s (wanted 10 m)",
                                                       " UAV 2 not up after 1 s (wanted 10 m)"]
    assert "disarmed" in lines[0] and lines[1].endswith("no state; its agent's log says why")
