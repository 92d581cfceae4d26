"""The slot grid, slot accounting and rolling percentiles."""

import math

import numpy as np
import pytest

from agent.slots import SlotCounter, SlotGrid
from agent.stats import AgentCounters, Rolling


def test_every_agent_computes_the_same_grid_from_the_epoch():
    a, b = SlotGrid(100.0, 0.1), SlotGrid(100.0, 0.1, 0.4)
    assert a == b
    assert a.start_s(7) == pytest.approx(100.7) and a.compute_s(7) == pytest.approx(100.74)
    assert a.next_slot(100.7) == 7 and a.next_slot(100.7001) == 8
    assert a.next_slot(99.95) == 0  # a clock a little behind the epoch waits for slot 0
    assert a.delta_s == pytest.approx(0.04)


def test_skipped_slots_are_counted_and_a_new_grid_starts_over():
    c = SlotCounter()
    for k in (5, 6, 9, 10):  # 7 and 8 run past
        c.take(k)
    assert c.steps == 4 and c.missed == 2
    c.regrid()
    c.take(0)
    assert c.missed == 2


def test_bad_grids():
    for period, fraction in ((0.0, 0.4), (math.nan, 0.4), (0.1, 0.0), (0.1, 0.95)):
        with pytest.raises(ValueError):
            SlotGrid(0.0, period, fraction)


def test_rolling_percentiles():
    r = Rolling(size=100)
    assert math.isnan(r.median())
    for k in range(200):
        r.add(k)
    assert len(r) == 100
    assert r.median() == pytest.approx(149.5)
    assert 197 < r.p99() <= 199 and r.max() == 199


def test_link_totals():
    c = AgentCounters()
    c.link(2).used += 3
    c.link(3).dropped += 1
    c.link(3).stale += 1
    t = c.link_totals()
    assert (t.used, t.dropped, t.stale, t.total) == (3, 1, 1, 5)
    assert c.link(2).up_ratio() == 1.0


def test_median_p99_in_one_pass_equals_each_alone():
    r = Rolling(size=50)
    assert all(math.isnan(v) for v in r.median_p99())
    for i in range(120):  # past the size: the last 50 count
        r.add((i * 7919) % 101 / 3.0)
    assert r.median_p99() == (r.median(), r.p99())


def test_rolling_percentiles_are_numpys_linear_ones():
    rng = np.random.default_rng(5)
    for size in (1, 2, 3, 10, 999, 1000):
        r = Rolling(size=size)
        values = rng.exponential(0.02, size)
        for v in values:
            r.add(v)
        for q in (0.0, 1.0, 50.0, 99.0, 100.0):
            assert r.percentile(q) == pytest.approx(float(np.percentile(values, q)), rel=1e-12, abs=0.0)
