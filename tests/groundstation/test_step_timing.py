"""The synchronous-step verdict from the agents' stats (groundstation.step_timing)."""

import dataclasses

from agent.bus.payloads import LinkStat, UavStats
from groundstation.step_timing import step_timing


def stats(uav_id, **changes):
    base = UavStats(id=uav_id, stamp_s=100.0, period_s=0.25, steps=1000, missed_deadlines=0,
                    neighbour_age_p50_s=0.101, neighbour_age_p99_s=0.11, step_delay_s=0.1,
                    arrival_p50_ms=2.0, arrival_p99_ms=9.0, arrival_min_ms=0.5,
                    compute_lateness_p99_ms=4.0,
                    links=(LinkStat(peer_id=3 - uav_id, used=990, late=10),))
    return dataclasses.replace(base, **changes)


def test_a_swarm_on_time_is_synchronous():
    t = step_timing([stats(1), stats(2)])
    assert t.synchronous and t.reasons == ()
    assert (t.agents, t.steps, t.used_states, t.late_states) == (2, 2000, 1980, 20)
    assert t.line().endswith(": synchronous") and "delta 100 ms" in t.line()
    assert t.as_dict()["synchronous"] is True


def test_each_way_of_not_being_synchronous_is_named():
    cases = {
        "slots missed": stats(1, missed_deadlines=30),
        "after their slot": stats(1, neighbour_age_p99_s=0.2),  # past 100 + 75 ms
        "clock skew": stats(1, arrival_min_ms=-30.0),  # over a quarter of delta
    }
    for words, bad in cases.items():
        t = step_timing([bad, stats(2)])
        assert not t.synchronous and len(t.reasons) == 1 and words in t.reasons[0], (words, t.reasons)
        assert "NOT SYNCHRONOUS" in t.line()


def test_late_states_are_dropped_links_not_a_broken_step():
    t = step_timing([stats(1, links=(LinkStat(peer_id=2, used=700, late=300),)), stats(2)])
    assert t.synchronous and t.late_states == 310
    assert "310 states late" in t.line()


def test_a_skew_within_a_quarter_of_delta_and_no_stats_yet():
    assert step_timing([stats(1, arrival_min_ms=-20.0), stats(2)]).synchronous
    empty = step_timing([])
    assert empty.synchronous and empty.line() == "step: no agent stats yet"
