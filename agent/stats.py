"""Timing and link accounting of one agent: deadlines, rolling percentiles, link counters.

Pure bookkeeping with injected times, so the control loop's accounting is testable without a
clock. What the agent publishes once a second in its ``UavStats`` comes from here.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np


class DeadlineSchedule:
    """Absolute deadlines ``start_s + k * period_s``; a step that overruns skips and counts.

    Scheduling on absolute deadlines (not "sleep one period after each step") keeps the
    control rate exact on average; when a step ends after the next deadline, the deadlines it
    ran past are counted as missed and the schedule resumes at the next one still ahead.
    """

    def __init__(self, period_s: float, start_s: float) -> None:
        if not (math.isfinite(period_s) and period_s > 0.0):
            raise ValueError(f"control period must be > 0 s, got {period_s}")
        self.period_s = period_s
        self.next_s = start_s
        self.missed = 0
        self.steps = 0

    def done(self, now_s: float) -> float:
        """Record a step finished at ``now_s``; return the next deadline (absolute)."""
        self.steps += 1
        self.next_s += self.period_s
        if now_s > self.next_s:
            behind = math.floor((now_s - self.next_s) / self.period_s) + 1
            self.missed += behind
            self.next_s += behind * self.period_s
        return self.next_s

    def retime(self, period_s: float, now_s: float) -> None:
        """Change the period (a new sigma) starting from ``now_s``."""
        if not (math.isfinite(period_s) and period_s > 0.0):
            raise ValueError(f"control period must be > 0 s, got {period_s}")
        self.period_s = period_s
        self.next_s = now_s + period_s


class Rolling:
    """The last ``size`` samples of one quantity, for median and p99."""

    def __init__(self, size: int = 1000) -> None:
        self._values: deque[float] = deque(maxlen=size)

    def add(self, value: float) -> None:
        self._values.append(float(value))

    def __len__(self) -> int:
        return len(self._values)

    def percentile(self, q: float) -> float:
        """``q``-th percentile (0..100); NaN when empty."""
        if not self._values:
            return math.nan
        return float(np.percentile(np.fromiter(self._values, float), q))

    def median(self) -> float:
        return self.percentile(50.0)

    def p99(self) -> float:
        return self.percentile(99.0)

    def max(self) -> float:
        return max(self._values) if self._values else math.nan


@dataclass
class LinkCounters:
    """Per-neighbour outcome of each control step, summed since the agent started.

    At every step each UAV the topology row names as a neighbour ends in exactly one bucket:
    ``used`` (its fresh state went into the control step), ``stale`` (no state within the
    staleness bound: a broken link), ``dropped`` (the link model said the link is down at this
    slot, loss, burst or schedule) or ``out_of_range`` (beyond the link range).
    """

    used: int = 0
    stale: int = 0
    dropped: int = 0
    out_of_range: int = 0

    @property
    def total(self) -> int:
        return self.used + self.stale + self.dropped + self.out_of_range

    def up_ratio(self) -> float:
        return self.used / self.total if self.total else math.nan


@dataclass
class AgentCounters:
    """Everything one agent counts, in one place."""

    links: dict[int, LinkCounters] = field(default_factory=dict)
    bad_payloads: int = 0
    rejected_settings: int = 0
    applied_settings: int = 0
    setpoints_sent: int = 0
    vehicle_unhealthy_steps: int = 0

    def link(self, uav_id: int) -> LinkCounters:
        counters = self.links.get(uav_id)
        if counters is None:
            counters = self.links[uav_id] = LinkCounters()
        return counters

    def link_totals(self) -> LinkCounters:
        out = LinkCounters()
        for c in self.links.values():
            out.used += c.used
            out.stale += c.stale
            out.dropped += c.dropped
            out.out_of_range += c.out_of_range
        return out
