"""Deadline accounting and rolling percentiles."""

import math

import pytest

from agent.stats import AgentCounters, DeadlineSchedule, Rolling


def test_on_time_steps_keep_absolute_deadlines():
    d = DeadlineSchedule(period_s=0.1, start_s=0.0)
    assert d.done(0.01) == pytest.approx(0.1)
    assert d.done(0.12) == pytest.approx(0.2)  # late start of a step does not drift the grid
    assert d.missed == 0 and d.steps == 2


def test_overrun_counts_every_deadline_run_past():
    d = DeadlineSchedule(period_s=0.1, start_s=0.0)
    nxt = d.done(0.35)  # deadlines 0.1, 0.2, 0.3 passed while the step ran
    assert d.missed == 3 and nxt == pytest.approx(0.4)


def test_retime_and_bad_period():
    d = DeadlineSchedule(0.1, 0.0)
    d.retime(0.25, now_s=1.0)
    assert d.next_s == pytest.approx(1.25)
    with pytest.raises(ValueError):
        DeadlineSchedule(0.0, 0.0)
    with pytest.raises(ValueError):
        d.retime(math.nan, 0.0)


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
