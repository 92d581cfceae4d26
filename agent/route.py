"""The route follower: a virtual leader moving along NED waypoints at a set speed.

The formation controller (12) only acts on differences between UAVs, so adding the same moving
point to every offset would not move the swarm at all. The route therefore enters the control
step as a *virtual leader*: one extra neighbour row whose state is the leader's position and
velocity and whose formation offset is the origin of the formation frame. Every agent computes
the same leader from the same route setting and the shared clock, so the swarm is pinned to one
point that moves along the route, and the formation centre (the frame origin of the offsets)
follows it.

The leader starts at the first waypoint at ``start_s`` and moves along the polyline at
``speed_mps``; it stops at the last waypoint (or starts over when ``loop`` is set).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from agent.errors import AgentError


class RouteError(AgentError, ValueError):
    """A route that cannot be flown (too few points, non-finite numbers, bad speed)."""


@dataclass(frozen=True)
class Route:
    """Waypoints ``(K, dim)`` in the swarm frame, leader speed, and when the leader sets off.

    ``start_s`` is in simulated seconds of the run's clock (wall seconds x speedup), so a
    route means the same thing at any speedup.
    """

    waypoints_ned_m: np.ndarray
    speed_mps: float
    start_s: float
    loop: bool = False

    def __post_init__(self) -> None:
        wp = np.array(self.waypoints_ned_m, dtype=float)
        if wp.ndim != 2 or wp.shape[0] < 1 or wp.shape[1] not in (2, 3):
            raise RouteError(f"route waypoints must be (K, 2|3) with K >= 1, got {wp.shape}")
        if not np.all(np.isfinite(wp)):
            raise RouteError("route waypoints must be finite numbers")
        if not (np.isfinite(self.speed_mps) and self.speed_mps > 0.0):
            raise RouteError(f"route speed must be > 0 m/s, got {self.speed_mps}")
        if not np.isfinite(self.start_s):
            raise RouteError("route start time must be finite")
        wp.setflags(write=False)
        object.__setattr__(self, "waypoints_ned_m", wp)

    @property
    def length_m(self) -> float:
        return float(np.sum(_segment_lengths(self.waypoints_ned_m)))


def _segment_lengths(wp: np.ndarray) -> np.ndarray:
    return np.linalg.norm(np.diff(wp, axis=0), axis=1)


def leader_at(route: Route, t_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Position and velocity ``(dim,)`` of the virtual leader at simulated time ``t_s``.

    Before ``start_s`` the leader waits at the first waypoint; after the end it rests at the
    last one (zero velocity) unless the route loops back to its first point.
    """
    wp = route.waypoints_ned_m
    seg = _segment_lengths(wp)
    total = float(np.sum(seg))
    dim = wp.shape[1]
    travelled = max(0.0, (t_s - route.start_s) * route.speed_mps)
    if total <= 0.0:
        return wp[0].copy(), np.zeros(dim)
    if route.loop:
        closing = float(np.linalg.norm(wp[0] - wp[-1]))
        wp = np.vstack([wp, wp[:1]])
        seg = np.append(seg, closing)
        travelled %= total + closing
    elif travelled >= total:
        return wp[-1].copy(), np.zeros(dim)
    ends = np.cumsum(seg)
    # ends[k-1] <= travelled < ends[k], so segment k has a positive length even when a
    # waypoint is repeated
    k = min(int(np.searchsorted(ends, travelled, side="right")), len(seg) - 1)
    into = travelled - (ends[k] - seg[k])
    direction = (wp[k + 1] - wp[k]) / seg[k]
    return wp[k] + direction * into, direction * route.speed_mps
