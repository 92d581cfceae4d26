"""Whether a swarm flew the synchronous step, from its agents' UavStats (agent.slots).

(12) and (17) are analysed for a synchronous step: u_i(k) from every neighbour's x_j(k). A
run in which agents skipped slots, steps used their states long after delta, or a sender's
clock ran ahead of a receiver's, did not fly that step; the run summary and the live status
say so, with the reason. A neighbour's state not in by t_k + delta is not such a reason: the
step leaves it out, a dropped link of the paper's switching topology, and it is counted
(``late_states``) beside the link model's drops.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import asdict, dataclass

from agent.bus.payloads import UavStats

#: Share of skipped slots above which a run is not called synchronous: one in a hundred (a
#: step that overran under load) leaves a run whose steps were the paper's; more is a run
#: that tests something else.
MAX_MISSED_SHARE = 0.01
#: A state used later than delta plus this share of the rest of the period was used by a step
#: that ran late (scheduling jitter of a loaded machine is a few milliseconds).
MAX_AGE_OVER_DELTA_SHARE = 0.5
#: A neighbour's state received before its slot's instant came from a clock ahead of the
#: receiver's (on one host, arrivals are never negative). Up to this share of delta the slots'
#: instants differ by little against the period and no state is made late by it
#: (docs/architecture.md, "The synchronous step"); more is a run whose steps were not at one
#: instant.
MAX_SKEW_SHARE_OF_DELTA = 0.25


@dataclass(frozen=True)
class StepTiming:
    agents: int
    period_s: float | None
    delta_s: float | None
    steps: int
    missed_slots: int
    used_states: int
    late_states: int
    other_slot_states: int
    worst_age_p99_s: float | None
    worst_arrival_p99_ms: float | None
    min_arrival_ms: float | None
    worst_compute_lateness_p99_ms: float | None

    @property
    def reasons(self) -> tuple[str, ...]:
        """Why this was not the synchronous step (empty: it was)."""
        out = []
        if self.steps and self.missed_slots > MAX_MISSED_SHARE * (self.steps + self.missed_slots):
            out.append(f"{self.missed_slots} slots missed in {self.steps + self.missed_slots}")
        if (self.worst_age_p99_s is not None and self.delta_s is not None and self.period_s
                and self.worst_age_p99_s > self.delta_s + MAX_AGE_OVER_DELTA_SHARE * (self.period_s - self.delta_s)):
            out.append(f"states used {self.worst_age_p99_s * 1e3:.0f} ms after their slot (p99), "
                       f"delta {self.delta_s * 1e3:.0f} ms")
        if (self.min_arrival_ms is not None and self.delta_s is not None
                and -self.min_arrival_ms > MAX_SKEW_SHARE_OF_DELTA * self.delta_s * 1e3):
            out.append(f"clock skew: a state came in {-self.min_arrival_ms:.0f} ms before its slot's "
                       "instant by the receiver's clock")
        return tuple(out)

    @property
    def synchronous(self) -> bool:
        return not self.reasons

    def as_dict(self) -> dict:
        out = {k: (round(v, 4) if isinstance(v, float) else v) for k, v in asdict(self).items()}
        return {**out, "synchronous": self.synchronous, "not_synchronous": list(self.reasons)}

    def line(self) -> str:
        """One line for the live status."""
        if not self.agents:
            return "step: no agent stats yet"
        head = (f"step T {_ms(self.period_s)} ms, delta {_ms(self.delta_s)} ms; arrivals p99 "
                f"{_num(self.worst_arrival_p99_ms)} ms; {self.missed_slots} slots missed, "
                f"{self.late_states} states late")
        return f"{head}: synchronous" if self.synchronous else f"{head}: NOT SYNCHRONOUS ({'; '.join(self.reasons)})"


def step_timing(stats: Iterable[UavStats]) -> StepTiming:
    """The swarm's step timing from each agent's newest UavStats."""
    stats = list(stats)

    def worst(name: str, pick=max) -> float | None:
        values = [getattr(st, name) for st in stats if getattr(st, name) is not None]
        return pick(values) if values else None

    links = [link for st in stats for link in st.links]
    return StepTiming(
        agents=len(stats), period_s=worst("period_s"), delta_s=worst("step_delay_s"),
        steps=sum(st.steps for st in stats), missed_slots=sum(st.missed_deadlines for st in stats),
        used_states=sum(link.used for link in links), late_states=sum(link.late for link in links),
        other_slot_states=sum(st.other_slot_states for st in stats),
        worst_age_p99_s=worst("neighbour_age_p99_s"), worst_arrival_p99_ms=worst("arrival_p99_ms"),
        min_arrival_ms=worst("arrival_min_ms", min),
        worst_compute_lateness_p99_ms=worst("compute_lateness_p99_ms"))


def _ms(value_s: float | None) -> str:
    return "-" if value_s is None else f"{value_s * 1e3:.0f}"


def _num(value: float | None) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value:.0f}"
