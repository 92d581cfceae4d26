"""agent.interest: which UAVs' states a process of agents needs (pure logic)."""

from __future__ import annotations

import math

import numpy as np

from agent.bus.keys import REGION_CELL_M, cell_of
from agent.interest import Hosted, cells_within, reach_m, wanted_by, wanted_ids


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


def test_each_co_hosted_agent_wants_its_own_neighbours_and_reach_not_the_others():
    a = Hosted(1, (0.0, 0.0, 0.0), frozenset({5}), reach_m=10.0)
    b = Hosted(2, (1000.0, 0.0, 0.0), frozenset({6}), reach_m=10.0)
    cells = {1: (0, 0), 2: (40, 0), 3: (0, 0), 4: (40, 0), 5: (80, 80), 6: (-80, 80)}
    # 3 near 1, 4 near 2, 5 and 6 far neighbours, 7 present with no cell: wanted by both
    assert wanted_by([a, b], cells, range(1, 8)) == {1: {3, 5, 7}, 2: {4, 6, 7}}
    # 4 comes into 1's reach too
    assert wanted_by([a, b], cells | {4: (0, 0)}, range(1, 8)) == {1: {3, 4, 5, 7}, 2: {6, 7}}


def test_a_co_hosted_uav_with_no_cell_is_wanted_by_the_others_as_any_uav_with_none():
    a = Hosted(1, (0.0, 0.0, 0.0), frozenset(), reach_m=10.0)
    b = Hosted(2, None, frozenset(), reach_m=10.0)  # no position yet: no region token
    assert wanted_by([a, b], {1: (0, 0)}, {1, 2}) == {1: {2}, 2: set()}


def test_each_agent_wants_by_the_rules_of_one_and_the_process_their_union():
    rng = np.random.default_rng(11)
    for _ in range(100):
        n = int(rng.integers(2, 30))
        places = rng.uniform(-100, 100, (n, 2))
        cells = {j: cell_of(places[j - 1]) for j in range(1, n + 1) if rng.random() < 0.9}
        ids = rng.choice(np.arange(1, n + 1), int(rng.integers(1, n)), replace=False).tolist()
        hosted = [Hosted(i, (*places[i - 1], -10.0) if rng.random() < 0.9 else None,
                         frozenset(int(j) for j in rng.integers(1, n + 1, 2)), float(rng.uniform(5, 60)))
                  for i in ids]
        present = {j for j in range(1, n + 1) if rng.random() < 0.95}
        each = wanted_by(hosted, cells, present)
        for h in hosted:  # what wanted_ids wants for a process of this agent alone
            alone = wanted_ids([h], cells, present)
            assert each[h.uav_id] == alone and h.uav_id not in alone
        assert wanted_ids(hosted, cells, present) == set().union(*each.values())
