"""The paper's collision-avoidance controller (17), vectorised over UAVs.

    u_i = a_i1 + a_i2 + a_i3   (each term as a unit vector, or zero)

Decisions where the paper leaves room (see DESIGN.md):

- a_i1, away from an obstacle within c. Read literally, "-a v_obs" (v_obs the obstacle's unit
  velocity) pushes a UAV that sits in front of an oncoming obstacle back towards it. We use a
  direction that never closes the distance: the unit vector from the obstacle to the UAV when
  the obstacle is moving away (relative to the UAV), and, when the UAV is ahead of the
  obstacle's relative motion, the unit vector that leaves the obstacle's relative line of travel
  sideways (so a UAV does not try to outrun a faster obstacle along its path but widens the
  miss distance). Its dot product with the obstacle-to-UAV direction is never negative.
  ``tests/maths/test_avoidance.py`` flies both readings against an oncoming obstacle.
- a_i2's heading = phi_a mean_j(w_ij v_j/|v_j|) + phi_p P_i + phi_n e_i. The alignment term
  averages over the communication neighbours of W(t), as in the paper. P_i is Pearce et al. (PNAS 2014)'s
  projection term over the UAVs the focal UAV senses (the ``max_sensed`` nearest other rows
  within ``sense_radius_m``): each sensed UAV of radius ``body_radius_m`` at distance d shades the
  directions within asin(body/d) of it; P_i is the mean of the unit vectors pointing at the
  boundary of the union of those shadows. In 2-D the boundary is a set of points on the
  circle and P_i is exact. In 3-D the shadows are spherical caps; the boundary of their union is
  a set of circle arcs, which are found exactly (each cap's circle minus the intervals inside
  other caps), and the arc-length mean of the boundary directions is integrated in closed form,
  so the 3-D term is exact too (to rounding; the test states the agreement with brute-force
  sampling). No boundary (no neighbours, or a fully shaded view) gives P_i = 0.
  e_i is a random unit vector per UAV drawn from ``rng`` (or given as ``noise``).
  a_i2 is a heading: Pearce's model, like Vicsek's, sets each bird's direction of flight at
  constant speed. Used as an acceleration it would speed every avoiding UAV up along its
  neighbours' heading without end (to the speed limit), scattering the swarm. So a UAV applies
  it as the acceleration that turns its velocity to that heading at unchanged speed within one
  control period, (|v_i| a2_hat - v_i) / sigma, expressed in units of accel_mps2 and capped at
  length 1 like the other two terms.
- a_i3: the unit vector of the sum of unit vectors away from every UAV that is, or within
  ``lookahead_s`` at the current velocities will be, closer than c0 (each direction the sum of
  the one away from the closest approach, which steps aside, and the one away from where the
  other UAV is now, which brakes), each weighted by the inverse of the time to its closest
  approach (at most 1 / URGENT_S), so the most imminent threat leads, as in time-to-collision
  models of pedestrian crowds (Karamouzas et al., PRL 2014). Read literally ("d < c0" now), the push comes too late at sample times:
  two UAVs closing at 5 m/s cross a 1.5 m safety zone within one 0.5 s control period.
  ``lookahead_s = 0`` is the literal reading. A pair closing faster than a fixed look-ahead can
  stop gets the look-ahead it needs to (:func:`threat_horizon`); only UAVs within the sensing
  radius count (a_i3 can only push away from what it senses), so the demo senses 30 m.
  At a (near) exact hit a_i3 brakes and steps aside (:func:`repulsion_direction`).
- Priorities: a_i3 first (the UAVs closest to a collision are each other's), then a_i1, then
  a_i2: a lower term loses any component against a higher one (the escape never pushes a UAV
  into a neighbour, aligning never undoes an escape). Measured over 64 seeded runs of the
  intruder scenario (seeds 0-63, 400 steps; ``bench/bench_intruder_seeds.py``), with the
  braking, urgency-weighted a_i3, the closing-speed look-ahead and the escape speed of a_i1:
  no run had a UAV touch the intruder, two (47, 59) had a UAV pair closer than 1 m (0.87 and
  0.63 m), and two (8, 31) had not re-formed by step 400; which ones moves with rounding (the
  runs are chaotic). Before the escape speed and the urgency weights: no close pair, one
  touch, three not re-formed; a plain sum had 3 close-pair runs in 32. In the agents' flight
  (latency, vehicle lag) the escape speed is what kept fleeing UAVs from scattering at the
  speed limit. The controller is a heuristic, not a proof of safety.
- The sum s of the three terms (each of length at most 1) is a direction, not an acceleration
  a vehicle can fly: u = accel_mps2 * s / max(|s|, 1), so |u| never exceeds the acceleration
  limit.

A local call (the agent: itself at row 0, others after) gives row 0 the same u as the full
swarm call if its arrays hold every UAV within ``sense_radius_m`` of it (rows outside its
communication neighbourhood have zero W entries) and it uses the same noise vector.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import sparse

from agent.maths.errors import ParameterError
from agent.maths.formation import as_adjacency
from agent.maths.neighbours import NeighbourIndex
from agent.maths.vectors import cap_length, row_dot, row_norm, sum_rows_by, unit

TWO_PI = 2.0 * math.pi
#: a_i3 weighs each threat by 1 / (time to its closest approach), at most 1 / URGENT_S
URGENT_S = 0.5
_GROUP_SPAN = 5.0 * TWO_PI  # room for three copies of [0, 2pi) plus an interval width


@dataclass(frozen=True)
class AvoidanceParams:
    """Parameters of (17) and of Algorithm 1's switching.

    c_m: external safe distance c (an obstacle's surface closer than this triggers avoidance);
    c0_m: internal safe distance c0 between UAVs; accel_mps2: the acceleration u is scaled to;
    phi_a/phi_p/phi_n: weights of alignment, projection and noise (sum to 1); hysteresis_m: a
    UAV in avoidance returns to formation only once the obstacle is c + hysteresis away;
    sense_radius_m: how far a UAV senses other UAVs for the projection term; body_radius_m:
    a UAV's radius (the size of the shadow it casts); lookahead_s: how far ahead the internal
    safe distance is checked at the current velocities; max_sensed: at most this many of the
    nearest UAVs within the sensing radius count (farther ones cast small shadows, mostly
    behind nearer ones, and in 3-D the exact projection costs the square of the count);
    escape_speed_mps: the speed at which a UAV opens its distance from an obstacle within c
    that a_i1 builds up and then holds (it pushes no further once the UAV moves away that fast).
    """

    c_m: float = 12.0
    c0_m: float = 2.5
    accel_mps2: float = 3.0
    phi_a: float = 0.6
    phi_p: float = 0.3
    phi_n: float = 0.1
    hysteresis_m: float = 2.0
    sense_radius_m: float = 20.0
    body_radius_m: float = 0.5
    lookahead_s: float = 2.0
    max_sensed: int = 24
    escape_speed_mps: float = 3.0

    def __post_init__(self) -> None:
        if isinstance(self.max_sensed, bool) or not isinstance(self.max_sensed, int) or self.max_sensed < 1:
            raise ParameterError(f"avoidance max_sensed must be a positive integer, got {self.max_sensed!r}")
        values = {name: getattr(self, name) for name in self.__dataclass_fields__}
        for name, value in values.items():
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ParameterError(f"avoidance {name} must be a finite number, got {value!r}")
        for name in ("c_m", "c0_m", "accel_mps2", "sense_radius_m", "body_radius_m", "escape_speed_mps"):
            if values[name] <= 0:
                raise ParameterError(f"avoidance {name} must be positive, got {values[name]!r}")
        for name in ("hysteresis_m", "lookahead_s"):
            if values[name] < 0:
                raise ParameterError(f"avoidance {name} must be >= 0, got {values[name]!r}")
        phis = (self.phi_a, self.phi_p, self.phi_n)
        if any(p < 0 or p > 1 for p in phis) or abs(sum(phis) - 1.0) > 1e-9:
            raise ParameterError(f"phi_a + phi_p + phi_n must be 1 with each in [0, 1], got {phis}")


def _side_vector(direction: np.ndarray) -> np.ndarray:
    """A fixed unit vector perpendicular to each direction: the horizontal +90 degree turn
    (north -> east), or north when the direction is vertical or zero."""
    side = np.zeros_like(direction)
    side[..., 0] = -direction[..., 1]
    side[..., 1] = direction[..., 0]
    norm = row_norm(side)[..., None]
    fallback = np.zeros_like(direction)
    fallback[..., 0] = 1.0
    return np.where(norm > 1e-9, side / np.maximum(norm, 1e-300), fallback)


def obstacle_distance(x, obstacle_pos, obstacle_radius_m) -> np.ndarray:
    """Distance (N,) from each UAV to the nearest obstacle surface (inf without obstacles)."""
    x = np.asarray(x, dtype=float)
    pos = np.asarray(obstacle_pos, dtype=float).reshape(-1, x.shape[1])
    if len(pos) == 0:
        return np.full(len(x), np.inf)
    radius = np.broadcast_to(np.asarray(obstacle_radius_m, dtype=float), (len(pos),))
    dist = row_norm(x[:, None, :] - pos[None, :, :]) - radius[None, :]
    return dist.min(axis=1)


def _escape_terms(x, obstacle_pos, obstacle_vel, obstacle_radius_m, c_m: float, v):
    """Per UAV and obstacle (N, M, ...): the unit away-and-sideways direction, the obstacle's
    velocity relative to the UAV, and whether the obstacle's surface is within c."""
    x = np.asarray(x, dtype=float)
    dim = x.shape[1]
    pos = np.asarray(obstacle_pos, dtype=float).reshape(-1, dim)
    vel = np.asarray(obstacle_vel, dtype=float).reshape(-1, dim)
    radius = np.broadcast_to(np.asarray(obstacle_radius_m, dtype=float), (len(pos),))
    rel = x[:, None, :] - pos[None, :, :]  # (N, M, dim) obstacle -> UAV
    dist = row_norm(rel)
    rel_vel = vel[None, :, :] - (0.0 if v is None else np.asarray(v, dtype=float)[:, None, :])
    heading = np.broadcast_to(unit(rel_vel), rel.shape)
    side = _side_vector(heading)
    away = np.where(dist[..., None] > 1e-9, rel / np.maximum(dist, 1e-300)[..., None], side)
    along = row_dot(rel, heading)[..., None]
    lateral = rel - along * heading
    lat_norm = row_norm(lateral)[..., None]
    lateral = np.where(lat_norm > 1e-6, lateral / np.maximum(lat_norm, 1e-300), side)
    direction = unit(np.where(along > 0, lateral, away))
    within = (dist - radius[None, :]) < c_m
    return direction, np.broadcast_to(rel_vel, rel.shape), within


def escape_direction(x, obstacle_pos, obstacle_vel, obstacle_radius_m, c_m: float,
                     v=None) -> np.ndarray:
    """The unit vector a_i1 (N, dim): the sum over obstacles within c of the away-and-sideways
    direction described in the module docstring, normalised; zero for UAVs with none within c.
    With the UAVs' velocities ``v`` the obstacle's motion is taken relative to each UAV."""
    x = np.asarray(x, dtype=float)
    if np.size(obstacle_pos) == 0:
        return np.zeros_like(x)
    direction, _, within = _escape_terms(x, obstacle_pos, obstacle_vel, obstacle_radius_m, c_m, v)
    return _escape_sum(direction, within)


def _escape_sum(direction: np.ndarray, within: np.ndarray) -> np.ndarray:
    """The unit sum over the obstacles within c of each UAV's escape directions (N, dim)."""
    return unit(np.sum(np.where(within[..., None], direction, 0.0), axis=1))


def escape_input(x, v, obstacle_pos, obstacle_vel, obstacle_radius_m, params: "AvoidanceParams",
                 sigma: float) -> tuple[np.ndarray, np.ndarray]:
    """a_i1 as an acceleration in units of ``accel_mps2`` (N, dim), length at most 1, and the
    unit escape direction of :func:`escape_direction` (N, dim) it lies along. The push: along
    each direction of :func:`escape_direction`, what brings the UAV's opening speed from that
    obstacle up to ``escape_speed_mps`` within one control period, and nothing once it opens
    faster. A unit push for as long as an obstacle is within c (the literal a_i1) accelerates
    a fleeing UAV all the way to the speed limit, and a_i2 keeps that speed: in the demo, UAVs
    avoiding a 2 m/s intruder scattered at 8 m/s and came within 1 m of each other."""
    x = np.asarray(x, dtype=float)
    if np.size(obstacle_pos) == 0:
        return np.zeros_like(x), np.zeros_like(x)
    direction, rel_vel, within = _escape_terms(x, obstacle_pos, obstacle_vel, obstacle_radius_m,
                                               params.c_m, v)
    opening = -row_dot(rel_vel, direction)
    deficit = np.where(within, np.maximum(params.escape_speed_mps - opening, 0.0), 0.0)
    push = np.sum(direction * deficit[..., None], axis=1) / (sigma * params.accel_mps2)
    return cap_length(push, 1.0), _escape_sum(direction, within)


def _circular_union(group: np.ndarray, lo: np.ndarray, width: np.ndarray, n_groups: int):
    """Union, per group, of circle arcs [lo, lo + width] (0 <= width < 2pi).

    Returns ``(g, start, end, full)``: the merged arcs of each group not entirely covered
    (start in [0, 2pi), end - start < 2pi) and a bool (n_groups,) marking groups whose arcs
    cover the whole circle. Vectorised: three copies of each arc (shifted by 0, 2pi, 4pi) on
    the real line, groups kept apart by an offset; the merged pieces that start in
    [2pi, 4pi) are exactly the merged arcs on the circle.
    """
    full = np.zeros(n_groups, dtype=bool)
    if len(group) == 0:
        empty = np.zeros(0)
        return np.zeros(0, dtype=int), empty, empty, full
    lo = np.mod(lo, TWO_PI)
    offset = group * _GROUP_SPAN
    starts = np.concatenate([lo + offset + s for s in (0.0, TWO_PI, 2 * TWO_PI)])
    ends = starts + np.tile(width, 3)
    groups = np.tile(group, 3)
    order = np.argsort(starts, kind="stable")
    starts, ends, groups = starts[order], ends[order], groups[order]
    run_end = np.maximum.accumulate(ends)
    new = np.ones(len(starts), dtype=bool)
    new[1:] = starts[1:] > run_end[:-1]
    first = np.flatnonzero(new)
    last = np.append(first[1:] - 1, len(starts) - 1)
    comp_g = groups[first]
    comp_s = starts[first] - comp_g * _GROUP_SPAN - TWO_PI
    comp_e = run_end[last] - comp_g * _GROUP_SPAN - TWO_PI
    keep = (comp_s >= 0.0) & (comp_s < TWO_PI)
    comp_g, comp_s, comp_e = comp_g[keep], comp_s[keep], comp_e[keep]
    full[comp_g[comp_e - comp_s >= TWO_PI - 1e-12]] = True
    has_arcs = np.zeros(n_groups, dtype=bool)
    has_arcs[group] = True
    has_comp = np.zeros(n_groups, dtype=bool)
    has_comp[comp_g] = True
    full |= has_arcs & ~has_comp
    ok = ~full[comp_g]
    return comp_g[ok], comp_s[ok], comp_e[ok], full


def _sensed_pairs(x: np.ndarray, rows: np.ndarray, params: AvoidanceParams,
                  neighbours: NeighbourIndex | None = None):
    """(focal row, other row, distance) for the nearest ``max_sensed`` other UAVs within
    ``sense_radius_m`` of each focal row."""
    index = neighbours if neighbours is not None else NeighbourIndex(x)
    return index.nearest(rows, params.sense_radius_m, params.max_sensed)


def _threat_pairs(x: np.ndarray, v: np.ndarray, params: AvoidanceParams,
                  neighbours: NeighbourIndex | None = None):
    """(focal, other) of every sensed pair (other among focal's ``max_sensed`` nearest within
    ``sense_radius_m``) that can come inside c0 within the look-ahead, with possibly some that
    cannot, in no particular order. A pair with relative velocity dv closes at most |dv| over
    a horizon of at most max(lookahead_s, |dv| / accel_mps2) (:func:`threat_horizon`), so a
    pair farther apart than c0 plus that never counts: the search goes out to that radius at
    the swarm's velocity spread (mostly a few metres instead of the whole sensing radius),
    and each pair found is kept within its own."""
    index = neighbours if neighbours is not None else NeighbourIndex(x)

    def reach(dv, most=np.maximum):  # the rounding margin never drops a pair that counts
        horizon = most(params.lookahead_s, dv / params.accel_mps2) if params.lookahead_s > 0 else 0.0
        return (params.c0_m + dv * horizon) * (1.0 + 1e-9) + 1e-9

    # the spread is one number: Python's max and arithmetic (the same doubles, no numpy calls)
    radius = min(reach(index.velocity_spread(v), max), params.sense_radius_m)
    i, j, dist = index.pairs(radius)
    if not len(i):  # nothing within reach (a formed swarm): the same empty pairs, sooner
        return i, j
    keep = dist <= reach(row_norm(v[i] - v[j]))
    i, j, dist = i[keep], j[keep], dist[keep]
    focal, other, dist = np.concatenate([i, j]), np.concatenate([j, i]), np.concatenate([dist, dist])
    sensed = dist <= index.kth_distance(radius, params.max_sensed)[focal]
    return focal[sensed], other[sensed]


def closest_approach(rel_pos: np.ndarray, rel_vel: np.ndarray, horizon_s):
    """Relative position (P, dim) at the closest approach within [0, horizon_s] (a number or one
    per pair) of pairs moving at constant relative velocity, its length, and its time (P,)."""
    speed2 = row_dot(rel_vel, rel_vel)
    t = np.divide(-row_dot(rel_pos, rel_vel), speed2, out=np.zeros(len(speed2)),
                  where=speed2 > 1e-12)
    t = np.clip(t, 0.0, horizon_s)
    closest = rel_pos + rel_vel * t[:, None]
    return closest, row_norm(closest), t


def threat_horizon(rel_pos: np.ndarray, rel_vel: np.ndarray, params: AvoidanceParams) -> np.ndarray:
    """Look-ahead (P,) in seconds per pair: ``lookahead_s``, or, for a pair closing faster,
    the time the two UAVs need to cancel their closing speed braking at half of
    ``accel_mps2`` each (the other half is the margin for the vehicles' lag: a neighbour seen a
    control period late, then a first-order velocity loop). Zero stays the literal reading.
    A fixed 2 s look-ahead sees a pair closing at 12 m/s (two UAVs re-forming at 6 m/s each,
    which the formation controller reaches) 24 m out, but stopping takes 18 m of that and the
    lags metres more: in the demo such pairs met at 0.2 m. Pairs closing slowly (formation
    neighbours settling into their slots) keep the fixed look-ahead, so the trigger does not
    fire more often there."""
    if params.lookahead_s <= 0:
        return np.zeros(len(rel_pos))
    dist = row_norm(rel_pos)
    closing = np.maximum(-row_dot(rel_pos, rel_vel) / np.maximum(dist, 1e-9), 0.0)
    return np.maximum(params.lookahead_s, closing / params.accel_mps2)


def crowded(x, v, params: AvoidanceParams, neighbours: NeighbourIndex | None = None) -> np.ndarray:
    """(N,) bool: UAVs with a sensed UAV inside c0 now or within the look-ahead (as a_i3 sees it).
    ``neighbours``: the step's index of x (built here if not given)."""
    x = np.asarray(x, dtype=float)
    v = np.asarray(v, dtype=float)
    n = len(x)
    out = np.zeros(n, dtype=bool)
    if n < 2:
        return out
    # the UAVs a_i3 can push away from: the sensed ones (a threat beyond the sensing radius
    # would switch a UAV to (17) with nothing in it to act on)
    i, _, approach = _threats(x, v, params, neighbours)
    out[i[approach[3] < params.c0_m]] = True
    return out


def _approach(x, v, params: AvoidanceParams, focal, other):
    """The pairs' relative positions and velocities, and their closest approach within the
    look-ahead (:func:`closest_approach` over :func:`threat_horizon`)."""
    rel_pos, rel_vel = x[focal] - x[other], v[focal] - v[other]
    return (rel_pos, rel_vel, *closest_approach(rel_pos, rel_vel, threat_horizon(rel_pos, rel_vel, params)))


def _threats(x, v, params: AvoidanceParams, neighbours: NeighbourIndex | None):
    """(focal, other, :func:`_approach`) of the threat pairs, once per step: crowded and
    keep_clear of one step both ask."""
    index = neighbours if neighbours is not None else NeighbourIndex(x)
    key = ("threats", params, v.tobytes())
    if key not in index.memo:
        focal, other = _threat_pairs(x, v, params, index)
        if len(focal):
            approach = _approach(x, v, params, focal, other)
        else:  # (what _approach gives for no pairs, without its dozen numpy calls)
            none = np.zeros((0, x.shape[1]))
            approach = (none, none, none, np.zeros(0), np.zeros(0))
        index.memo[key] = focal, other, approach
    return index.memo[key]


def _shadow_half_angle(dist: np.ndarray, body_radius_m: float) -> np.ndarray:
    return np.arcsin(np.clip(body_radius_m / np.maximum(dist, 1e-12), 0.0, 1.0))


def projection_term_2d(x, focal, other, body_radius_m: float) -> np.ndarray:
    """Pearce's projection term (N, 2): for each focal UAV, the mean unit vector to the edges of
    the union of the angular intervals shaded by its ``other`` UAVs (pairs focal[k], other[k])."""
    x = np.asarray(x, dtype=float)
    n = len(x)
    out = np.zeros((n, 2))
    if len(focal) == 0:
        return out
    rel = x[other] - x[focal]
    dist = row_norm(rel)
    centre = np.arctan2(rel[:, 1], rel[:, 0])  # angle from north towards east
    half = _shadow_half_angle(dist, body_radius_m)
    g, start, end, _ = _circular_union(focal, centre - half, 2.0 * half, n)
    edge_g = np.concatenate([g, g])
    edge_angle = np.concatenate([start, end])
    out = sum_rows_by(edge_g, np.stack([np.cos(edge_angle), np.sin(edge_angle)], axis=1), n)
    count = np.bincount(edge_g, minlength=n)
    return np.divide(out, count[:, None], out=out, where=count[:, None] > 0)


def _basis(axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    helper = np.zeros_like(axis)
    use_y = np.abs(axis[:, 0]) > 0.9
    helper[~use_y, 0] = 1.0
    helper[use_y, 1] = 1.0
    e1 = unit(helper - row_dot(helper, axis)[..., None] * axis)
    return e1, np.cross(axis, e1)


def projection_term_3d(x, focal, other, body_radius_m: float) -> np.ndarray:
    """Pearce's projection term on the sphere (N, 3): for each focal UAV, the arc-length mean of
    the unit vectors to the boundary of the union of the caps shaded by its ``other`` UAVs."""
    x = np.asarray(x, dtype=float)
    n = len(x)
    out = np.zeros((n, 3))
    if len(focal) == 0:
        return out
    order = np.argsort(focal, kind="stable")
    focal, other = focal[order], other[order]
    rel = x[other] - x[focal]
    dist = row_norm(rel)
    axis = rel / np.maximum(dist, 1e-12)[:, None]
    alpha = _shadow_half_angle(dist, body_radius_m)
    e1, e2 = _basis(axis)
    cos_a, sin_a = np.cos(alpha), np.sin(alpha)
    n_caps = len(focal)

    # every ordered pair (p, q) of distinct caps of the same focal UAV
    counts = np.bincount(focal, minlength=n)
    first = np.cumsum(counts) - counts
    reps = counts[focal]
    p = np.repeat(np.arange(n_caps), reps)
    q = first[focal[p]] + (np.arange(len(p)) - np.repeat(np.cumsum(reps) - reps, reps))
    keep = p != q
    p, q = p[keep], q[keep]

    # the points of circle p inside cap q satisfy A + B cos(phi - phi0) > cos(alpha_q)
    a_coef = cos_a[p] * row_dot(axis[p], axis[q])
    bx = sin_a[p] * row_dot(e1[p], axis[q])
    by = sin_a[p] * row_dot(e2[p], axis[q])
    b_coef = np.hypot(bx, by)
    threshold = np.divide(cos_a[q] - a_coef, b_coef, out=np.full(len(p), np.inf), where=b_coef > 1e-12)
    concentric_inside = (b_coef <= 1e-12) & (a_coef > cos_a[q])
    threshold = np.where(concentric_inside, -np.inf, threshold)
    covered = np.zeros(n_caps, dtype=bool)
    covered[p[threshold <= -1.0]] = True
    partial = (threshold > -1.0) & (threshold < 1.0)
    half = np.arccos(np.clip(threshold[partial], -1.0, 1.0))
    phi0 = np.arctan2(by[partial], bx[partial])
    g, start, end, full = _circular_union(p[partial], phi0 - half, 2.0 * half, n_caps)
    covered |= full

    def arc_integral(cap, a, b):  # integral of the boundary direction over phi in [a, b]
        return (cos_a[cap, None] * axis[cap] * (b - a)[:, None]
                + sin_a[cap, None] * (e1[cap] * (np.sin(b) - np.sin(a))[:, None]
                                      - e2[cap] * (np.cos(b) - np.cos(a))[:, None]))

    caps = np.arange(n_caps)
    vec = arc_integral(caps, np.zeros(n_caps), np.full(n_caps, TWO_PI))
    measure = np.full(n_caps, TWO_PI)
    np.subtract.at(vec, g, arc_integral(g, start, end))
    np.subtract.at(measure, g, end - start)
    vec[covered] = 0.0
    measure[covered] = 0.0
    # arc length element: sin(alpha) dphi
    weighted = vec * sin_a[:, None]
    length = np.maximum(measure, 0.0) * sin_a
    out = sum_rows_by(focal, weighted, n)
    total = np.bincount(focal, weights=length, minlength=n)
    return np.divide(out, total[:, None], out=out, where=total[:, None] > 1e-15)


def projection_term(x, focal, other, body_radius_m: float) -> np.ndarray:
    """The projection term for 2-D or 3-D positions."""
    dim = np.shape(x)[1]
    if dim == 2:
        return projection_term_2d(x, focal, other, body_radius_m)
    if dim == 3:
        return projection_term_3d(x, focal, other, body_radius_m)
    raise ParameterError(f"positions must be 2-D or 3-D, got dim={dim}")


def _without_component_against(vec: np.ndarray, safe: np.ndarray) -> np.ndarray:
    """vec without its component opposite to the unit (or zero) vectors ``safe``: a lower
    priority term may steer sideways but never undo the safety term."""
    against = np.minimum(row_dot(vec, safe)[..., None], 0.0)
    return vec - against * safe


def repulsion_direction(x, v, params: AvoidanceParams, focal, other) -> np.ndarray:
    """a_i3 (N, dim): per focal UAV, the unit vector of the sum of the unit vectors away from
    each of its ``other`` UAVs (pairs focal[k], other[k]) that comes inside c0 within the
    look-ahead (:func:`threat_horizon`), each half sidestep, half brake; zero if none."""
    x = np.asarray(x, dtype=float)
    v = np.asarray(v, dtype=float)
    return _repulsion(params, focal, _approach(x, v, params, focal, other), len(x))


def _repulsion(params: AvoidanceParams, focal, approach, n: int) -> np.ndarray:
    """:func:`repulsion_direction` (n, dim) from the pairs' :func:`_approach`."""
    rel_pos, _, rel_closest, dist_closest, t_closest = approach
    close = dist_closest < params.c0_m
    # Each threat: step aside (away from the closest approach) and brake (away from where the
    # other is now). Sideways alone leaves the closing speed, and the formation input's
    # component along it, to the vehicles' lags: in the demo, pairs closing at 5 m/s met.
    # At a (near) exact hit the closest-approach direction vanishes (or is the noise of a
    # period-old view): the sidestep is a quarter turn from the braking direction, the same
    # way for both UAVs of a head-on pair (each to its left while flying at the other), so
    # they part; braking alone stops them and the formation input, which cannot choose a
    # side either, flies them back at each other (measured: 0.03 m after three such cycles).
    now = unit(rel_pos[close])
    aside = unit(rel_closest[close])
    hit = ~(dist_closest[close] > 0.01 * params.c0_m)
    if hit.any():  # (rare: the quarter turns only where they are used)
        aside = np.where(hit[:, None], _side_vector(now), aside)
    away = aside + now
    # The sooner the closest approach, the more a threat counts: in a jam (a UAV between a
    # slow one ahead and one behind) equal weights cancel braking against being pushed on,
    # and the demo's forming had queues of UAVs closing on each other at 2.5 m/s.
    urgency = 1.0 / np.maximum(t_closest[close], URGENT_S)
    return unit(sum_rows_by(focal[close], unit(away) * urgency[:, None], n))


def keep_clear(x, v, u_formation, params: AvoidanceParams,
               neighbours: NeighbourIndex | None = None) -> np.ndarray:
    """(N, dim): the formation input, capped to the acceleration limit, plus a_i3 at the
    acceleration limit, the sum scaled like (17): for UAVs with no obstacle near but another
    UAV inside c0, so they keep re-forming while they clear each other."""
    x = np.asarray(x, dtype=float)
    v = np.asarray(v, dtype=float)
    focal, _, approach = _threats(x, v, params, neighbours)
    a3 = _repulsion(params, focal, approach, len(x))
    s = a3 + _without_component_against(
        cap_length(np.asarray(u_formation, dtype=float) / params.accel_mps2, 1.0), a3)
    return s * (params.accel_mps2 / np.maximum(row_norm(s)[..., None], 1.0))


def avoidance_input(x, v, w, obstacle_pos, obstacle_vel, obstacle_radius_m,
                    params: AvoidanceParams, rng: np.random.Generator | None,
                    noise=None, rows=None, sigma: float = 1.0,
                    neighbours: NeighbourIndex | None = None) -> np.ndarray:
    """Control inputs u (N, dim) of (17) for the UAVs in ``rows`` (all by default; other rows
    are zero). Obstacles are (M, dim) positions and velocities and (M,) radii (M may be 0).
    ``noise`` (N, dim) overrides the random unit vectors drawn from ``rng``; ``sigma`` is the
    control period over which a_i2 turns the velocity; ``neighbours`` the step's index of x."""
    x = np.asarray(x, dtype=float)
    v = np.asarray(v, dtype=float)
    w = as_adjacency(w)
    n, dim = x.shape
    rows = np.arange(n) if rows is None else np.asarray(rows, dtype=int).reshape(-1)
    u = np.zeros((n, dim))
    if len(rows) == 0:
        return u

    a1, escape = escape_input(x[rows], v[rows], obstacle_pos, obstacle_vel, obstacle_radius_m,
                              params, sigma)

    if sparse.issparse(w):  # the whole product and link count: cheaper than slicing rows out
        w = sparse.csr_matrix(w)
        entry_row = np.repeat(np.arange(n), np.diff(w.indptr))
        n_nbrs = np.bincount(entry_row[w.data != 0], minlength=n)[rows]
    else:
        n_nbrs = np.count_nonzero(w[rows], axis=1)
    align = np.divide(np.asarray(w @ unit(v))[rows], n_nbrs[:, None], out=np.zeros((len(rows), dim)),
                      where=n_nbrs[:, None] > 0)
    focal, other, _ = _sensed_pairs(x, rows, params, neighbours)
    projection = projection_term(x, focal, other, params.body_radius_m)[rows]
    if noise is not None:
        e = unit(np.asarray(noise, dtype=float).reshape(n, dim)[rows])
    elif params.phi_n > 0:
        if rng is None:
            raise ParameterError("avoidance with phi_n > 0 needs an rng (or explicit noise)")
        e = unit(rng.standard_normal((len(rows), dim)))
    else:
        e = np.zeros((len(rows), dim))
    heading = unit(params.phi_a * align + params.phi_p * projection + params.phi_n * e)
    v_rows = v[rows]
    speed = row_norm(v_rows)[..., None]
    a2 = cap_length((speed * heading - v_rows) / (sigma * params.accel_mps2), 1.0)

    a3 = repulsion_direction(x, v, params, focal, other)[rows]

    # aligning never turns a UAV back towards an obstacle, even one it already leaves fast enough
    a2 = _without_component_against(_without_component_against(a2, escape), a3)
    s = a3 + _without_component_against(a1, a3) + a2
    scale = params.accel_mps2 / np.maximum(row_norm(s)[..., None], 1.0)
    u[rows] = s * scale
    return u
