"""A distributed run against the agents' own step in lock step (groundstation.agent_lockstep).

Shared by tests/agent/test_e2e_swarm.py (which asserts loosely) and
bench/bench_sync_agreement.py (which prints). The distributed run's slot-k states say where
each UAV was at t_k (agent.slots); the reference starts from the slot-k0 states of the first
step that could use the change (a setting, a track), with the settings the swarm runs, and is
flown slot for slot.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from agent.bus.payloads import IntruderTrack, UavState
from agent.maths import metrics
from agent.slots import SlotGrid
from groundstation.agent_lockstep import AgentsRun, fly_agents



@dataclass(frozen=True, eq=False)
class Agreement:
    first_slot: int
    distributed: np.ndarray  # (K+1, N, 3) slot-k positions of the distributed run
    reference: AgentsRun
    missing_states: int  # slot-k states missing from the observer's history (taken from k-1)

    def formation_errors(self, offsets) -> tuple[np.ndarray, np.ndarray]:
        f = np.asarray(offsets, dtype=float)
        dim = f.shape[1]
        return (np.array([metrics.formation_error(x[:, :dim], f) for x in self.distributed]),
                self.reference.formation_error(f))

    def formation_error_rms(self, offsets) -> float:
        """RMS of the formation error curves' difference, over the reference curve's RMS."""
        ours, ref = self.formation_errors(offsets)
        return float(math.sqrt(np.mean((ours - ref) ** 2)) / math.sqrt(np.mean(ref ** 2)))


def grid_of(history: Sequence[tuple[float, UavState]], period_s: float, delta_fraction: float) -> SlotGrid:
    """The slot grid the states were published on (stamp = epoch + slot x period)."""
    st = next(st for _t, st in reversed(history) if st.slot is not None)
    return SlotGrid(st.stamp_s - st.slot * period_s, period_s, delta_fraction)


def slot_states(history, ids) -> dict[int, dict[int, UavState]]:
    """slot -> UAV id -> its state of that slot."""
    out: dict[int, dict[int, UavState]] = {}
    for _t, st in history:
        if st.slot is not None and st.id in ids:
            out.setdefault(st.slot, {})[st.id] = st
    return out


def agreement(swarm, history, grid: SlotGrid, since_s: float, slots: int,
              intruders: Sequence[IntruderTrack] = ()) -> Agreement:
    """The distributed run from the first step computed after ``since_s`` (wall), ``slots``
    steps on, and the reference flown from its states with the settings the swarm runs."""
    ids = list(range(1, swarm.n + 1))
    by_slot = slot_states(history, set(ids))
    # The first step computed after since_s. A state is periodic and sent with congestion
    # control "drop", and an observer under load misses some (bench/README.md): a UAV's
    # missing state at k0 is its newest before, moved on to t_k0 along its velocity.
    k0 = grid.next_slot(since_s - grid.delta_s)
    start = dict(by_slot.get(k0, {}))
    for i in ids:
        if i not in start:
            before = [by_slot[k][i] for k in sorted(by_slot) if k < k0 and i in by_slot[k]]
            if not before:
                raise AssertionError(f"the run has no state of UAV {i} up to slot {k0}")
            st = before[-1]
            ahead_s = (k0 - st.slot) * grid.period_s * swarm.speedup
            start[i] = dataclasses.replace(st, slot=k0, pos_ned_m=tuple(
                np.add(st.pos_ned_m, np.multiply(st.vel_ned_mps, ahead_s))))
    by_slot[k0] = start
    slots = min(slots, max(by_slot) - k0)  # as far as the history goes
    missing = 0
    frames = []
    last = by_slot[k0]
    for k in range(k0, k0 + slots + 1):
        states = by_slot.get(k, {})
        row = []
        for i in ids:
            st = states.get(i)
            if st is None:  # the observer missed it: the UAV's state of the slot before
                missing += 1
                st = last[i]
            row.append(st)
        last = {i: st for i, st in zip(ids, row)}
        frames.append(np.array([st.pos_ned_m for st in row]))
    start = by_slot[k0]
    settings = list(swarm.bus.fetch_settings().values())
    ref = fly_agents(settings, [start[i].pos_ned_m for i in ids], [start[i].vel_ned_mps for i in ids],
                     k0, slots, swarm.speedup, intruders)
    return Agreement(k0, np.array(frames), ref, missing)
