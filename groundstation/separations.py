"""How close the vehicles came to each other, by their own telemetry (a recording).

A scenario's live watch measures separations from the agents' states on the bus: positions
each agent last had from its vehicle, moved on to the state's stamp along its velocity. On a
loaded machine those lag and jump (a demo run on two cores: the bus put UAVs 5 and 7 0.91 m
apart, a "collision", while the positions the vehicles themselves sent never came closer
than 1.66 m). The summary's separations and collisions are the vehicles'
(:func:`closest_approaches`); the bus's figure is kept beside them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from groundstation.recording import Recording, on_grid

GRID_S = 0.05  # wall seconds; positions arrive at 10-50 Hz and are interpolated between


@dataclass(frozen=True)
class Closest:
    min_separation_m: float  # inf if no two vehicles were ever airborne together
    pair: tuple[int, int] | None
    t_s: float | None  # wall time of the closest approach
    collisions: int  # approaches closer than the collision distance, one per approach


def closest_approaches(rec: Recording, collision_distance_m: float, airborne_above_m: float,
                       grid_s: float = GRID_S) -> Closest:
    """Pairs count while both are higher than ``airborne_above_m`` over the origin; a pair
    counts a collision when it comes closer than ``collision_distance_m``, and again only
    after it has separated."""
    g = on_grid(rec, grid_s)
    pos = g.pos_ned_m
    air = -pos[:, :, 2] > airborne_above_m
    best, best_pair, best_t, collisions = math.inf, None, None, 0
    n = len(g.ids)
    for i in range(n):
        for j in range(i + 1, n):
            d = np.where(air[:, i] & air[:, j], np.linalg.norm(pos[:, i] - pos[:, j], axis=1), np.inf)
            close = d < collision_distance_m
            collisions += int(np.count_nonzero(close[1:] & ~close[:-1]) + close[0])
            k = int(np.argmin(d))
            if d[k] < best:
                best, best_pair, best_t = float(d[k]), (g.ids[i], g.ids[j]), float(g.t_s[k])
    return Closest(best, best_pair, best_t, collisions)
