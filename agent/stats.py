"""Timing and link accounting of one agent: rolling percentiles, link counters.

Pure bookkeeping with injected times, so the control loop's accounting is testable without a
clock. What the agent publishes once a second in its ``UavStats`` comes from here.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field


class Rolling:
    """The last ``size`` samples of one quantity, for median and p99."""

    def __init__(self, size: int = 1000) -> None:
        self._values: deque[float] = deque(maxlen=size)

    def add(self, value: float) -> None:
        self._values.append(float(value))

    def __len__(self) -> int:
        return len(self._values)

    def percentile(self, q: float) -> float:
        """``q``-th percentile (0..100), linear between the nearest ranks as numpy's default;
        NaN when empty."""
        return self._percentiles(sorted(self._values), q)[0]

    def median(self) -> float:
        return self.percentile(50.0)

    def median_p99(self) -> tuple[float, float]:
        """(median, p99) from one sort (NaN, NaN when empty): the stats of every co-hosted UAV
        take both, once a second (np.percentile's own machinery cost 5 % of a process of 25
        agents, py-spy)."""
        median, p99 = self._percentiles(sorted(self._values), 50.0, 99.0)
        return median, p99

    @staticmethod
    def _percentiles(ordered: list[float], *qs: float) -> list[float]:
        if not ordered:
            return [math.nan] * len(qs)
        out = []
        for q in qs:
            rank = (len(ordered) - 1) * q / 100.0
            lo = math.floor(rank)
            hi = min(lo + 1, len(ordered) - 1)
            out.append(ordered[lo] + (ordered[hi] - ordered[lo]) * (rank - lo))
        return out

    def p99(self) -> float:
        return self.percentile(99.0)

    def max(self) -> float:
        return max(self._values) if self._values else math.nan

    def min(self) -> float:
        return min(self._values) if self._values else math.nan


@dataclass
class LinkCounters:
    """Per-neighbour outcome of each control step, summed since the agent started.

    At every step each UAV the topology row names as a neighbour ends in exactly one bucket:
    ``used`` (its state of the step's slot went into the control step), ``late`` (it speaks,
    but its state of that slot had not come in when the step was computed), ``stale`` (no state
    within the staleness bound: a broken link), ``dropped`` (the link model said the link is down at this
    slot, loss, burst or schedule) or ``out_of_range`` (beyond the link range).
    """

    used: int = 0
    late: int = 0
    stale: int = 0
    dropped: int = 0
    out_of_range: int = 0

    @property
    def total(self) -> int:
        return self.used + self.late + self.stale + self.dropped + self.out_of_range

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
    other_slot_states: int = 0  # sensed UAVs placed from a state of another slot, moved on
    shield_interventions: int = 0  # steps the safety shield changed the command
    shield_infeasible_steps: int = 0  # ... and could not meet its constraints: it braked

    def link(self, uav_id: int) -> LinkCounters:
        counters = self.links.get(uav_id)
        if counters is None:
            counters = self.links[uav_id] = LinkCounters()
        return counters

    def link_totals(self) -> LinkCounters:
        out = LinkCounters()
        for c in self.links.values():
            out.used += c.used
            out.late += c.late
            out.stale += c.stale
            out.dropped += c.dropped
            out.out_of_range += c.out_of_range
        return out
