"""Which UAVs' states each agent of a process needs: pure logic, no bus.

An agent uses another UAV's state for two things (agent.loop): its topology neighbours' for the
formation controller (12), wherever they are, and every UAV's within the sensing radius for
the avoidance controller (17) and the shield. A process that hosts agents (agent.host)
subscribes to the states of the union of those over its UAVs (:func:`wanted_ids`), by per-UAV
key, so that the router forwards it those and not the whole swarm's: the deliveries per UAV
and step grow with the neighbours and the density, not with the swarm's size. It hands each
state only to the agents whose own set holds it (:func:`wanted_by`), so that an agent's
neighbour table holds what it needs, not what its co-hosted ones do. A co-hosted UAV is one
of the others to each of its co-hosted agents.

Who is near is known from the region tokens (agent.bus.regions): the cell each UAV is in. A UAV
is wanted when its cell comes within a hosted UAV's *reach*: the sensing radius plus the
distance the two can close while the interest catches up (:func:`reach_m`). Where this cannot
be known it errs towards more states, never fewer:

- a UAV present on the bus with no region token (no swarm-frame position yet, or an agent
  that does not hold one): wanted, wherever it is;
- a UAV whose token went (its agent died or left): its last cell still counts, as its
  vehicle holds there and is still sensed where it was last heard (agent.loop).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

from agent.bus.keys import REGION_CELL_M

Cell = tuple[int, int]

#: Wall seconds allowed from a UAV crossing into a cell to its states reaching a process that
#: wants them: its token moves at its next state (a control period, 0.1 s at 10 Hz), the
#: token and the subscription then cross the router (a few ms on loopback, measured by
#: tests/agent/test_interest_e2e.py; tens of ms over the multi-host test's added delays).
#: One second is several times that.
INTEREST_LAG_S = 1.0


@dataclass(frozen=True)
class Hosted:
    """What one hosted agent needs: its newest swarm-frame position (None: none yet), its
    topology neighbours' ids and its reach in metres (:func:`reach_m`)."""

    uav_id: int
    pos_ned_m: tuple[float, ...] | None
    neighbour_ids: frozenset[int]
    reach_m: float


def reach_m(sense_radius_m: float, max_speed_mps: float, speedup: float = 1.0) -> float:
    """How near another UAV's cell must be to be wanted: the sensing radius plus what two UAVs
    at ``max_speed_mps`` (vehicle time) close in INTEREST_LAG_S of wall time at ``speedup``."""
    return sense_radius_m + 2.0 * max_speed_mps * INTEREST_LAG_S * speedup


def cells_within(pos_ned_m: Sequence[float], radius_m: float) -> set[Cell]:
    """The cells any point within ``radius_m`` of ``pos_ned_m`` (north, east) can be in: the
    square of cells around the disc (a few more than the disc touches; never fewer)."""
    lo = [math.floor((float(c) - radius_m) / REGION_CELL_M) for c in pos_ned_m[:2]]
    hi = [math.floor((float(c) + radius_m) / REGION_CELL_M) for c in pos_ned_m[:2]]
    return {(i, j) for i in range(lo[0], hi[0] + 1) for j in range(lo[1], hi[1] + 1)}


def wanted_by(hosted: Iterable[Hosted], cells: Mapping[int, Cell],
              present: Iterable[int]) -> dict[int, frozenset[int]]:
    """The UAV ids whose states each hosted agent needs, by hosted UAV id: its topology
    neighbours, every UAV whose cell is within its reach, every present UAV with no cell; never
    its own (a co-hosted UAV is one of the others to it).

    ``cells``: the newest known cell of each UAV (hosted ones included); ``present``: the ids
    on the bus now.
    """
    uncelled = frozenset(j for j in present if j not in cells)
    out = {}
    for h in hosted:
        near = cells_within(h.pos_ned_m, h.reach_m) if h.pos_ned_m is not None else set()
        wanted = h.neighbour_ids | uncelled | {j for j, cell in cells.items() if cell in near}
        out[h.uav_id] = wanted - {h.uav_id}
    return out


def wanted_ids(hosted: Iterable[Hosted], cells: Mapping[int, Cell],
               present: Iterable[int]) -> frozenset[int]:
    """The UAV ids whose states any of the hosted agents needs (:func:`wanted_by`'s union): a
    hosted UAV's own id is in it only when another hosted one needs its states."""
    return frozenset().union(*wanted_by(hosted, cells, present).values())
