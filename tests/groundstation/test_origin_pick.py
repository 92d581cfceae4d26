"""Which origin the ground station takes from the swarm, and when a UAV counts as flying."""

from __future__ import annotations

from agent.bus.payloads import GeoPoint, UavState
from groundstation.swarm_control import flying, origin_from


def geo(lat_deg):
    return GeoPoint(lat_deg=lat_deg, lon_deg=149.0, alt_amsl_m=584.0)


def st(uav_id, *, home=None, here=None, armed=False, rel_alt=None):
    return UavState(id=uav_id, seq=0, stamp_s=1.0, vel_ned_mps=(0.0, 0.0, 0.0), home=home,
                    global_position=here, armed=armed, relative_alt_m=rel_alt)


def test_the_lowest_id_home_wins_over_any_position():
    states = {3: st(3, home=geo(-35.3)), 1: st(1, here=geo(-35.1)), 2: st(2, home=geo(-35.2))}
    pick = origin_from(states)
    assert (pick.uav_id, pick.source, pick.point) == (2, "home", geo(-35.2))
    setting = pick.setting()
    assert (setting.lat_deg, setting.lon_deg, setting.alt_m) == (-35.2, 149.0, 584.0)
    assert "UAV 2's home -35.2000000,149.0000000,584.0" == pick.describe()


def test_without_any_home_the_lowest_id_position_and_nothing_without_either():
    assert origin_from({2: st(2, here=geo(-35.2)), 1: st(1, here=geo(-35.1))}).uav_id == 1
    assert origin_from({1: st(1)}) is None
    assert origin_from({}) is None


def test_from_one_uav_its_home_else_its_position():
    states = {1: st(1, home=geo(-35.1)), 2: st(2, here=geo(-35.2))}
    assert origin_from(states, 2).source == "position"
    assert origin_from(states, 1).source == "home"
    assert origin_from(states, 7) is None


def test_flying_is_armed_and_off_the_ground_or_armed_at_an_unknown_height():
    assert not flying(st(1, armed=False, rel_alt=10.0))
    assert not flying(st(1, armed=True, rel_alt=0.2))
    assert flying(st(1, armed=True, rel_alt=10.0))
    assert flying(st(1, armed=True))
