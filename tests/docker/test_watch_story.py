"""What a failed by-hand flight prints of the two UAVs that came too close (readme_commands.Watch):
their states around the closest approach and what their stats counted then. Pure logic: the
states and stats are real payloads handed to the callbacks a SwarmBus would call."""

from __future__ import annotations

from agent.bus.payloads import LinkStat, UavState, UavStats
from tests.docker.readme_commands import STORY_S, Watch


class _Callbacks:
    def on_states(self, callback) -> None:
        self.state = callback

    def on_stats(self, callback) -> None:
        self.stats = callback


def _stats(uav: int, peer: int, stamp_s: float, steps: int, late: int, infeasible: int) -> UavStats:
    return UavStats(id=uav, stamp_s=stamp_s, period_s=0.5, steps=steps, shield_interventions=infeasible,
                    shield_infeasible_steps=infeasible, links=(LinkStat(peer_id=peer, used=steps - late, late=late),))


def test_the_story_tells_the_pairs_states_near_the_approach_and_what_their_stats_counted():
    bus = _Callbacks()
    watch = Watch(bus)
    t0 = 1_000.0
    for k in range(40):  # UAVs 1, 2 and 3 at 10 Hz for 4 s; 1 and 2 closest at t0 + 2
        for uav in (1, 2, 3):
            bus.state(UavState(id=uav, seq=k, stamp_s=t0 + 0.1 * k, slot=k, mode="avoid", armed=True,
                               shielded=uav == 2 and k == 20, pos_ned_m=(float(uav), 0.1 * k, -10.0),
                               vel_ned_mps=(0.0, 1.0, 0.0), cmd_vel_ned_mps=(0.0, 0.5, 0.0)),
                      t0 + 0.1 * k + 0.02)
    for uav, peer in ((1, 2), (2, 1)):
        bus.stats(_stats(uav, peer, t0 - 4.0, steps=100, late=1, infeasible=0), t0 - 4.0)
        bus.stats(_stats(uav, peer, t0 + 5.5, steps=119, late=4, infeasible=2), t0 + 5.5)
    story = watch.story(1, 2, t0 + 2.0).splitlines()
    told = [line for line in story if " UAV " in line and " slot " in line]
    # every state of the pair within STORY_S of the approach, none of UAV 3
    assert len(told) == 2 * sum(abs(0.1 * k + 0.02 - 2.0) <= STORY_S for k in range(40)) and not any(
        "UAV   3" in line for line in told)
    assert any("UAV   2 slot 20 avoid     shielded 1 pos (2.00, 2.00, -10.00)" in line and "age 0.020 s" in line
               for line in told)
    assert "  UAV 1 from -6.0 s to +3.5 s: steps +19, missed deadlines +0, shield +2 (infeasible +2)" in story[-2]
    assert story[-2].endswith("its link to 2: late +3, stale +0")
    assert story[-1].startswith("  UAV 2 from -6.0 s to +3.5 s:")
