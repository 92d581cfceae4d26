"""FlightWatch's measurements from UAV states (pure logic; states built by hand)."""

from __future__ import annotations

import math

import numpy as np

from agent.bus.payloads import UavState
from groundstation.scenario import IntruderPlan
from groundstation.scenario_run import FlightWatch


class ManualClock:
    """Simulated time = wall stamp (speedup 1, run started at stamp 0)."""

    speedup = 1.0

    def __init__(self):
        self.t = 0.0

    def now_s(self):
        return self.t

    def at(self, stamp_s):
        return stamp_s


def state(uav_id, north, east, mode="formation", stamp_s=1.0, vel=(0.0, 0.0, 0.0)):
    return UavState(id=uav_id, seq=0, stamp_s=stamp_s, pos_ned_m=(north, east, -10.0),
                    vel_ned_mps=vel, mode=mode, armed=True)


def watch(**kw):
    offsets = np.array([[0.0, 0.0], [0.0, 4.0]])
    return FlightWatch(n=2, offsets=offsets, collision_distance_m=1.0, clock=ManualClock(), **kw)


def test_separation_and_one_collision_per_approach():
    w = watch()
    w.airborne = True
    w.on_state(state(1, 0, 0), 0)
    w.on_state(state(2, 0, 4), 0)
    assert w.min_separation_m == 4.0 and w.collisions == 0
    w.on_state(state(2, 0, 0.5), 0)
    w.on_state(state(1, 0, 0.1), 0)  # still close: the same approach
    assert w.collisions == 1 and math.isclose(w.min_separation_m, 0.4)
    w.on_state(state(2, 0, 3), 0)
    w.on_state(state(2, 0, 0.2), 0)  # separated, then close again: a second collision
    assert w.collisions == 2


def test_separation_compares_positions_at_one_time():
    # head-on at 2 m/s each; states half a second apart: 5 m apart at the newer stamp
    w = watch()
    w.on_state(state(1, 0, 0, stamp_s=10.0, vel=(0.0, 2.0, 0.0)), 0)
    w.on_state(state(2, 0, 7, stamp_s=10.5, vel=(0.0, -2.0, 0.0)), 0)
    assert math.isclose(w.min_separation_m, 6.0)  # UAV 1 moved on 1 m by 10.5 s
    # a state older than the snapshot window (a dead agent's) is left out
    w.on_state(state(1, 0, 6.9, stamp_s=12.0), 0)
    assert math.isclose(w.min_separation_m, 6.0)


def test_formation_error_needs_every_uav():
    w = watch()
    w.on_state(state(1, 10, 10), 0)
    assert w.formation_error_m(w.snapshot()) == math.inf
    w.on_state(state(2, 10, 14), 0)
    assert w.formation_error_m(w.snapshot()) < 1e-9


def test_intruder_distance_counts_from_its_surface_while_its_track_is_live():
    plan = IntruderPlan("x", start_s=5.0, pos_ned_m=(0.0, -10.0, -10.0),
                        vel_ned_mps=(0.0, 1.0, 0.0), radius_m=1.0, duration_s=20.0)
    w = watch(intruders=(plan,))
    w.airborne = True
    w.on_state(state(1, 0, 0, stamp_s=1.0), 0)
    assert w.min_intruder_distance_m == math.inf  # no route yet: the track has not started
    w.route_t0_s = 0.0
    w.clock.t = 10.0  # 5 s into the track: at east -5
    assert w.place_intruders(w.clock.t) == [plan] and not w.intruders_done(w.clock.t)
    w.on_state(state(1, 0, 0, mode="avoid", stamp_s=10.0), 0)
    assert math.isclose(w.min_intruder_distance_m, 4.0) and w.avoided_by == {1}
    assert w.last_avoid_s == 10.0
    w.clock.t = 14.5  # at east -0.5: 0.5 m from its surface -> a collision with the intruder
    w.on_state(state(1, 0, 0, stamp_s=14.5), 0)
    assert w.intruder_collisions == 1 and w.collisions == 1
    w.clock.t = 30.0  # the track has ended
    assert w.live_intruders(w.clock.t) == [] and w.intruders_done(w.clock.t)


def test_an_aimed_intruder_meets_the_moving_formation_centre():
    plan = IntruderPlan("aimed", start_s=0.0, vel_ned_mps=(0.0, 4.0, 0.0), radius_m=1.0,
                        duration_s=20.0, cross_after_s=5.0)
    centre, formation_vel = np.array([10.0, 3.0, -10.0]), np.array([2.0, 0.0, 0.0])
    placed = plan.placed(centre, formation_vel)
    np.testing.assert_allclose(placed.position_at(5.0), centre + 5.0 * formation_vel)
    assert placed.placed(centre * 0, formation_vel) == placed  # placed once, then fixed
