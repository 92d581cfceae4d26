"""The synchronous step's time base: slot k of every agent starts at the same instant.

The paper's controllers are synchronous: step k of (12) and (17) uses every neighbour's state
x_j(k) of one instant. Every agent derives the same grid from its own clock,

    t_k = epoch_s + k * period_s        (period_s = sigma / speedup, wall seconds)

with ``epoch_s`` the revision time of the gains setting that set sigma (0 before any), so no
message is needed to agree on it. Each slot has two phases: at t_k the agent publishes its
state moved on to t_k, stamped with k; at t_k + delta it computes u(k) from the neighbours'
states of slot k only (a state not in by then is absent from the step: a dropped link).

On one host the clock is shared. Across hosts the agents' clocks must agree to well within
delta (NTP on a LAN keeps them within a few milliseconds; GPS time on a UAV to microseconds):
a clock ahead by e publishes and computes e early, so its states arrive e "later" at the
others, and a state is lost from step k when latency + e > delta (docs/architecture.md, "The
synchronous step"; tests/agent/test_clock_skew.py injects a skew).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

#: delta as a share of the period when the gains setting gives none. Measured on this 2-core
#: machine with 11 agents and their vehicles (bench_agent.py), a state comes in (its t_k to a
#: neighbour's receive) at 10 Hz: one process per agent, 24 ms at the median and 60 ms at p99
#: (load average 2-12; the agents all publish at one instant and contend for the cores), in
#: the demo (T = 250 ms, load 15) 54-63 ms at p99; the 11 agents co-hosted in one process,
#: 5 ms and 19 ms (load 2). 0.4 T covers the demo's p99 (no state late in three demo runs at
#: load 15) and the co-hosted one at 10 Hz, misses some 7 % of the states at 10 Hz with one
#: process per agent, and keeps the setpoint's latency under half a period; a state it misses
#: is a dropped link of the switching topology, counted. The age at use is delta plus some
#: 14 ms (a process's steps one after another): at 10 Hz 0.25 T gives a p99 of 39 ms, co-hosted
#: or on a quiet machine (bench/README.md), too few for one process per agent under load.
DEFAULT_DELTA_FRACTION = 0.4


@dataclass(frozen=True)
class SlotGrid:
    """Slot instants on the shared wall clock (``time.time()``)."""

    epoch_s: float
    period_s: float
    delta_fraction: float = DEFAULT_DELTA_FRACTION

    def __post_init__(self) -> None:
        if not (math.isfinite(self.period_s) and self.period_s > 0.0):
            raise ValueError(f"control period must be > 0 s, got {self.period_s}")
        if not (0.0 < self.delta_fraction <= 0.9):
            raise ValueError(f"delta fraction must be in (0, 0.9], got {self.delta_fraction}")

    @property
    def delta_s(self) -> float:
        return self.delta_fraction * self.period_s

    def start_s(self, k: int) -> float:
        """t_k: the instant slot k's states describe and are published at."""
        return self.epoch_s + k * self.period_s

    def compute_s(self, k: int) -> float:
        """t_k + delta: when step k is computed from the states of slot k."""
        return self.start_s(k) + self.delta_s

    def next_slot(self, now_s: float) -> int:
        """The first slot whose start is not yet past at ``now_s``."""
        k = math.ceil((now_s - self.epoch_s) / self.period_s)
        return k - 1 if self.start_s(k - 1) >= now_s else k  # the division's rounding


class SlotCounter:
    """Steps taken and slots skipped (a step that overran the next slot's start)."""

    def __init__(self) -> None:
        self.steps = 0
        self.missed = 0
        self._last: int | None = None

    def take(self, k: int) -> None:
        if self._last is not None and k > self._last + 1:
            self.missed += k - self._last - 1
        self._last = k
        self.steps += 1

    def regrid(self) -> None:
        """A new grid (a new period): slot numbers start over, nothing was skipped."""
        self._last = None
