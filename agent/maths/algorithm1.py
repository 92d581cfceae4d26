"""Algorithm 1: per UAV, the formation controller (12) unless an obstacle is near, then the
avoidance controller (17); then v(t+1) = v(t) + sigma u(t) within the vehicle's limits.

:func:`control_step` is the one step both the lock-step simulator (all UAVs at once) and an
agent (its own UAV at row 0, the UAVs it knows after, W a star around row 0) call: every term
of row i depends only on row i's own links and on the UAVs it senses, so row 0 of a local call
equals that UAV's row of the full call (see agent.maths.avoidance for what "senses" needs).

Switching with hysteresis (Remark 2 warns of chatter at distance c): a UAV enters avoidance
when an obstacle's surface is closer than c and returns to formation only when every obstacle
is at least c + hysteresis away. Another UAV inside the internal safe distance c0 is an
obstacle too (Algorithm 1 asks "is an obstacle detected?"): the formation controller alone
would fly two UAVs through each other while re-forming, so a UAV with a neighbour inside c0,
now or within the look-ahead (see agent.maths.avoidance), runs (17), whose a_i3 pushes it out.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from agent.maths.avoidance import AvoidanceParams, avoidance_input, crowded, keep_clear, obstacle_distance
from agent.maths.errors import ParameterError
from agent.maths.formation import formation_input
from agent.maths.limits import VehicleLimits, clamp_velocity
from agent.maths.neighbours import NeighbourIndex


@dataclass(frozen=True)
class Gains:
    """K = [k1, k2] of (3), shared by every axis."""

    k1: float
    k2: float

    def __post_init__(self) -> None:
        for name in ("k1", "k2"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ParameterError(f"gain {name} must be a finite number, got {value!r}")

    def __iter__(self):
        return iter((self.k1, self.k2))


@dataclass(frozen=True, eq=False)
class Obstacles:
    """Obstacles (intruders) in the swarm frame: positions and velocities (M, dim), radii (M,)."""

    pos_m: np.ndarray
    vel_mps: np.ndarray
    radius_m: np.ndarray

    def __post_init__(self) -> None:
        pos = np.asarray(self.pos_m, dtype=float)
        if pos.ndim != 2:
            raise ParameterError(f"obstacle positions must be (M, dim), got shape {pos.shape}")
        vel = np.asarray(self.vel_mps, dtype=float).reshape(pos.shape)
        radius = np.broadcast_to(np.asarray(self.radius_m, dtype=float), (len(pos),)).copy()
        if not (np.all(np.isfinite(pos)) and np.all(np.isfinite(vel)) and np.all(np.isfinite(radius))
                and np.all(radius >= 0)):
            raise ParameterError("obstacle positions, velocities and radii must be finite (radii >= 0)")
        object.__setattr__(self, "pos_m", pos)
        object.__setattr__(self, "vel_mps", vel)
        object.__setattr__(self, "radius_m", radius)

    @classmethod
    def none(cls, dim: int) -> "Obstacles":
        return _no_obstacles(dim)


@functools.lru_cache(maxsize=None)
def _no_obstacles(dim: int) -> Obstacles:
    # one shared empty set per dimension: its checks cost an agent's step 0.04 ms each time
    # (empty arrays: nothing in them to change)
    return Obstacles(np.zeros((0, dim)), np.zeros((0, dim)), np.zeros(0))


@dataclass(frozen=True, eq=False)
class StepResult:
    v_cmd: np.ndarray  # (N, dim) commanded velocity v(t+1), after the limits
    u: np.ndarray  # (N, dim) controller output u(t) before the limits
    avoid: np.ndarray  # (N,) bool, True where the avoidance controller ran
    obstacle_dist_m: np.ndarray  # (N,) to the nearest obstacle surface (inf without obstacles)
    crowded: np.ndarray  # (N,) bool, another UAV inside c0 (now or soon)


def select_avoid(prev_avoid, obstacle_dist_m, c_m: float, hysteresis_m: float) -> np.ndarray:
    """Algorithm 1's choice per UAV with hysteresis: enter below c, leave at c + hysteresis."""
    dist = np.asarray(obstacle_dist_m, dtype=float)
    prev = np.asarray(prev_avoid, dtype=bool)
    return (dist < c_m) | (prev & (dist < c_m + hysteresis_m))


def control_step(x, v, f, w, prev_avoid, obstacles: Obstacles | None, gains,
                 avoid_params: AvoidanceParams | None, limits: VehicleLimits | None,
                 sigma: float, rng: np.random.Generator | None, noise=None,
                 neighbours: NeighbourIndex | None = None) -> StepResult:
    """One control step of Algorithm 1 for every row of x, v (N, dim).

    ``avoid_params=None`` or no obstacles runs the formation controller everywhere.
    ``neighbours``: an index of x (agent.maths.neighbours) to share with the caller (the
    lock-step simulator hands the same one to the shield); one is built here if not given.
    """
    x = np.asarray(x, dtype=float)
    v = np.asarray(v, dtype=float)
    n, dim = x.shape
    k1, k2 = gains
    u = formation_input(x, v, f, w, k1, k2)
    if obstacles is None:
        obstacles = Obstacles.none(dim)
    dist = obstacle_distance(x, obstacles.pos_m, obstacles.radius_m)
    if avoid_params is None:
        avoid = near = np.zeros(n, dtype=bool)
    else:
        prev = np.zeros(n, dtype=bool) if prev_avoid is None else prev_avoid
        neighbours = neighbours if neighbours is not None else NeighbourIndex(x)
        near = crowded(x, v, avoid_params, neighbours)
        evade = select_avoid(prev, dist, avoid_params.c_m, avoid_params.hysteresis_m)
        avoid = evade | near
        if evade.any():
            rows = np.flatnonzero(evade)
            u_avoid = avoidance_input(x, v, w, obstacles.pos_m, obstacles.vel_mps,
                                      obstacles.radius_m, avoid_params, rng, noise=noise,
                                      rows=rows, sigma=sigma, neighbours=neighbours)
            u[rows] = u_avoid[rows]
        only_near = near & ~evade
        if only_near.any():
            u[only_near] = keep_clear(x, v, u, avoid_params, neighbours)[only_near]
    v_cmd = clamp_velocity(v, v + sigma * u, sigma, limits, x)
    return StepResult(v_cmd=v_cmd, u=u, avoid=avoid, obstacle_dist_m=dist, crowded=near)
