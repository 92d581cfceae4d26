"""agent.interest: which UAVs' states a process of agents needs (pure logic)."""

from __future__ import annotations

import math

import numpy as np

from agent.bus.keys import REGION_CELL_M, cell_of
from agent.interest import Hosted, cells_within, reach_m, wanted_ids


def test_the_cells_within_a_radius_cover_every_point_of_the_disc():
    rng = np.random.default_rng(7)
    for _ in range(200):
        centre = rng.uniform(-300, 300, 2)
        radius = rng.uniform(0.5, 80)
        cells = cells_within(centre, radius)
        for angle, frac in rng.uniform(0, 1, (50, 2)):
            p = centre + radius * frac * np.array([math.cos(2 * math.pi * angle), math.sin(2 * math.pi * angle)])
            assert cell_of(p) in cells
        # and not much more: the square of cells around the disc
        side = math.floor(2 * radius / REGION_CELL_M) + 2
        assert len(cells) <= side * side


def test_the_reach_is_the_sensing_radius_plus_what_two_uavs_close_in_the_lag():
    assert reach_m(20.0, 8.0) == 20.0 + 2 * 8.0 * 1.0
    assert reach_m(20.0, 8.0, speedup=2.0) == 20.0 + 2 * 8.0 * 2.0


def test_neighbours_anywhere_near_ones_and_those_without_a_cell_are_wanted():
    me = Hosted(1, (0.0, 0.0, -10.0), frozenset({2}), reach_m=30.0)
    cells = {1: (0, 0), 2: (40, 40), 3: (0, 1), 4: (40, 0), 6: (-2, -2)}
    present = {1, 2, 3, 4, 5, 6}
    # 2 a far neighbour, 3 near, 5 present with no cell, 6 in a corner cell of the reach;
    # 4 far away; 1 itself not (no other hosted UAV needs its states)
    assert wanted_ids([me], cells, present) == {2, 3, 5, 6}


def test_a_hosted_uav_without_a_position_wants_its_neighbours_and_the_uncelled_only():
    me = Hosted(1, None, frozenset({2}), reach_m=30.0)
    assert wanted_ids([me], {3: (0, 0)}, {2, 3, 4}) == {2, 4}


def test_co_hosted_uavs_take_each_others_states_only_when_one_needs_the_other():
    a = Hosted(1, (0.0, 0.0, 0.0), frozenset(), reach_m=10.0)
    b = Hosted(2, (5.0, 0.0, 0.0), frozenset(), reach_m=10.0)
    c = Hosted(3, (1000.0, 0.0, 0.0), frozenset({1}), reach_m=10.0)
    cells = {1: (0, 0), 2: (0, 0), 3: (40, 0)}
    # 1 and 2 sense each other; 3 wants its neighbour 1; nobody needs 3's
    assert wanted_ids([a, b, c], cells, {1, 2, 3}) == {1, 2}
