"""A distributed safety shield after Algorithm 1: safety barrier certificates for double
integrators with bounded acceleration (Wang, Ames and Egerstedt, "Safety barrier certificates
for collisions-free multirobot systems", IEEE T-RO 2017), in their decentralised form.

The barrier (T-RO eq. 13, homogeneous case) for UAVs i, j with dp = p_i - p_j, dv = v_i - v_j,
d = ||dp||, safety distance Ds and the total braking acceleration A the pair has:

    h_ij = sqrt(2 A (d - Ds)) + dp.dv / d        (A = 2 a_max for two UAVs: sqrt(4 a_max (d - Ds)))

h >= 0 says the closing speed -dp.dv/d can still be braked to zero before d reaches Ds. The
paper keeps h >= 0 with the continuous-time condition dh/dt >= -gamma h^3, i.e. the linear
constraint on the accelerations du = u_i - u_j

    -dp.du <= gamma h^3 d - (dv.dp)^2 / d^2 + ||dv||^2 + A dv.dp / sqrt(2 A (d - Ds)),

and splits it in halves: -dp.u_i <= b/2 for i, dp.u_j <= b/2 for j. An intruder brakes for
no one: A = a_max and the UAV takes the whole right-hand side.

Latency and lag (why the sampled-data form here, not the continuous one): a command chosen at
step t is flown from t + 1 on (model (1): x(t+1) = x(t) + sigma v(t), so x(t+1) is already
decided), and a vehicle's velocity loop follows a setpoint with a lag. With sigma = 0.5 s
the continuous condition checked at the samples does not bound what happens between them.
So the barrier is evaluated at the predicted state one period ahead, p^ = p + latency v (the
exact next position for model (1); latency 0 for the "commanded" model, whose next position
depends on the command), and its square root is replaced by the largest closing speed that
can still be braked when the vehicles react only after T = sigma + lag:

    s_max(D) = A (sqrt(T^2 + 2 D / A) - T),  D = d^ - Ds   (so T s + s^2 / (2 A) = D),
    s_max(D) = D / T for D < 0                             (open the gap back within T)

(s_max -> sqrt(2 A D) as T -> 0: the paper's barrier). With the decision the next velocity
command w (v(t+1)), the constraint is h(t+1) >= 0, i.e. linear in w:

    e.(w_i - w_j) >= -s_max(D),  e = dp^ / d^.

Braking distances over periods sum below T s + s^2/(2A) (a right Riemann sum of the
deceleration ramp), so from any state with h >= 0 full braking along e keeps d^ >= Ds and
keeps the next h >= 0: the constraint set is recursively feasible for a pair. Decentralised
split: with h' = s_max + e.(v_i - v_j) (the barrier if both held their velocity), UAV i takes
e.(w_i - v_i) >= -take and j the mirror, take = h'/2 (see Responsibility); against an intruder
(assumed to keep its velocity) the UAV takes e.(w_i - v_i) >= -h'.

Responsibility. The barrier assumes that only one UAV of a pair brakes (A = a_max, not the
paper's 2 a_max), and the constraint is split so that halves hold the pair as long as both
can do their half: with h' >= 0 (the pair may close faster by h') each UAV takes half of that
slack, as in the paper; with h' < 0 (the pair must open by -h', which happens only when one of
them could not do its half, e.g. squeezed between two others) each UAV makes all of it good,
as it would against an intruder. So a pair stays apart as long as one of the two meets its
constraint and the other closes on it no faster than it did: the paper's pure halves with
2 a_max let a UAV squeezed between two others (measured: three UAVs swapping places on a line)
take the pair to 0.58 m for a 1 m safety distance; this rule keeps 1.00 m.

Each UAV then solves its own QP: min ||w - w0||^2 over its own constraints and the
acceleration bound ||w - v|| <= a_max sigma (w0 the command of Algorithm 1). Rows whose w0
satisfies every constraint pass through bitwise. When the constraints cannot all hold (or
the speed limits of clamp_velocity would bend the answer off one) the UAV brakes as hard as
the limits allow: the command nearest to the full step a_max sigma along the escape direction
of its violated constraints, among those that close on nothing it senses faster than now
(e.(w - v) >= min(need, 0), which w = v always meets), and it is flagged.

Solver: an exact vectorised active set (:func:`solve_halfspace_qp`). The working set starts
as the constraints w0 violates; the optimum over a working set is the nearest feasible point
among the closed-form nearest points of its faces (every subset of at most dim constraints,
as an affine set and cut with the acceleration sphere); constraints that point violates join
and the step repeats (a relaxation's optimum that is feasible is the optimum). Only rows with
a violated constraint are solved; the pair list comes from the step's neighbour index
(agent.maths.neighbours, the one the controller used), limited to pairs near enough to bind
at the velocity spread flown. Measured on this 2-core machine (load average
15), 2-D, 50 UAVs a call each with 1-6 random constraints, all violated-or-near: this solver
16.7 ms a call; clarabel 0.11.1 (SOCP, the ball exact; one solve a UAV) 57.3 ms and answers
up to 1.7e-5 m/s apart (median 5.9e-9); scipy SLSQP 249 ms, agreeing with this solver to
1.1e-14 m/s. osqp would need the ball as a polytope. No dependency added. A whole call
(2026-12-21, load average 5, best of 5 CPU-time windows): 11 UAVs in the V cruising 0.15 ms;
1000 UAVs on a 3 m grid cruising together 1.0 ms (9.1 ms before the neighbour index), 25 ms
with velocities uniform in +-2 m/s per axis (594 held; 64 ms before).
"""

from __future__ import annotations

import functools
import itertools
import math
from dataclasses import dataclass

import numpy as np

from agent.maths.errors import ParameterError
from agent.maths.limits import VehicleLimits, clamp_velocity
from agent.maths.neighbours import NeighbourIndex, velocity_spread
from agent.maths.vectors import row_dot, row_norm, sum_rows_by, unit

FEASIBLE_TOL = 1e-9  # m/s: a constraint this close counts as holding (rounding of the solves)
MARGIN_M = 1e-6  # kept beyond the safety distance, so that rounding never ends a pair just inside


@dataclass(frozen=True)
class ShieldParams:
    """safety_distance_m: UAV-UAV centre distance kept (intruders: their radius plus half of
    it); share: the part of a pair's slack each UAV takes (0.5: the paper's halves; 1: all,
    as against an intruder; a deficit is always each one's whole); lag_s: the vehicle's
    velocity-loop lag; latency_s: how far ahead the positions are predicted (None: one
    control period); sense_radius_m: how far a UAV senses others and
    intruders (None: as far as a constraint can bind at the speeds flown)."""

    safety_distance_m: float = 1.0
    share: float = 0.5
    lag_s: float = 0.0
    latency_s: float | None = None
    sense_radius_m: float | None = None

    def __post_init__(self) -> None:
        if not (isinstance(self.share, (int, float)) and not isinstance(self.share, bool)
                and 0.5 <= self.share <= 1.0):
            raise ParameterError(f"shield share must be in [0.5, 1], got {self.share!r}")
        for name in ("safety_distance_m", "lag_s", "latency_s", "sense_radius_m"):
            value = getattr(self, name)
            if value is None and name in ("latency_s", "sense_radius_m"):
                continue
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise ParameterError(f"shield {name} must be a finite number, got {value!r}")
            positive = name in ("safety_distance_m", "sense_radius_m")
            if value < 0 or (positive and value == 0):
                raise ParameterError(f"shield {name} must be {'positive' if positive else '>= 0'}, got {value!r}")


@dataclass(frozen=True, eq=False)
class ShieldResult:
    v_cmd: np.ndarray  # (N, dim) the filtered velocity command
    intervened: np.ndarray  # (N,) bool: the command was changed
    infeasible: np.ndarray  # (N,) bool: the constraints could not all hold; the UAV brakes


def max_closing_speed(gap_m, accel_mps2, react_s: float) -> np.ndarray:
    """s_max: the closing speed that braking at ``accel_mps2`` after ``react_s`` stops within
    ``gap_m`` (negative gap: the opening speed that restores it within react_s)."""
    gap = np.asarray(gap_m, dtype=float)
    a = np.asarray(accel_mps2, dtype=float)
    if react_s <= 0:
        return np.where(gap >= 0, np.sqrt(2 * a * np.maximum(gap, 0.0)), -np.inf)
    inside = a * (np.sqrt(react_s ** 2 + 2 * np.maximum(gap, 0.0) / a) - react_s)
    return np.where(gap >= 0, inside, gap / react_s)


def _reach_m(closing_mps, accel_mps2, react_s: float, latency_s: float, own_mps) -> np.ndarray:
    """Beyond this gap a constraint cannot bind: the distance closed within the latency at the
    speeds now, then braked from ``closing_mps`` (the speeds now plus the command's change)."""
    return latency_s * own_mps + react_s * closing_mps + closing_mps ** 2 / (2 * accel_mps2)


def pair_reach_m(rel_speed_mps, params: ShieldParams, limits: VehicleLimits, sigma: float,
                 step_mps: float | None = None):
    """Beyond this distance a pair whose relative speed is ``rel_speed_mps`` (its closing speed
    now at most, and the predicted distance d^ >= d - latency times it) has no constraint that
    a command within ``step_mps`` of the velocities can break (see barrier_constraints)."""
    latency = sigma if params.latency_s is None else params.latency_s
    a = limits.max_accel_mps2
    step = a * sigma if step_mps is None else max(step_mps, a * sigma)
    dv = np.asarray(rel_speed_mps, dtype=float)
    out = params.safety_distance_m + MARGIN_M + _reach_m(dv + step / params.share, a, sigma + params.lag_s,
                                                         latency, dv)
    return out * (1.0 + 1e-9) + 1e-9  # rounding never drops a pair that binds


def pair_search_radius_m(v, params: ShieldParams, limits: VehicleLimits, sigma: float,
                         step_mps: float | None = None, neighbours: NeighbourIndex | None = None) -> float:
    """How far barrier_constraints looks for pairs: the reach at the swarm's velocity spread,
    within the sensing radius. The lock-step simulator asks its neighbour index for these
    pairs first, so that the controller's nearer pairs come from the same search."""
    sense = math.inf if params.sense_radius_m is None else params.sense_radius_m
    spread = neighbours.velocity_spread(v) if neighbours is not None else velocity_spread(v)
    return min(sense, float(pair_reach_m(spread, params, limits, sigma, step_mps)))


@dataclass(frozen=True, eq=False)
class Constraints:
    """Half-spaces normal.w >= bound, one per row, owned by UAV ``owner``."""

    owner: np.ndarray  # (K,) int
    normal: np.ndarray  # (K, dim) unit
    bound: np.ndarray  # (K,) m/s


def barrier_constraints(x, v, obstacle_pos, obstacle_vel, obstacle_radius, params: ShieldParams,
                        limits: VehicleLimits, sigma: float, step_mps: float | None = None,
                        neighbours: NeighbourIndex | None = None) -> Constraints:
    """Every UAV's constraints: one per UAV pair (each UAV its share) and one per intruder (the
    UAV all) within the sensing radius and near enough to bind: no command within ``step_mps`` of
    the velocities (default: the acceleration bound's step) can break a constraint left out
    (share h' >= step for a pair, h' >= step for an intruder), so leaving them out changes nothing.
    A pair's relative velocity is bounded by the swarm's velocity spread (a swarm cruising
    together has a small one), so the pairs are searched within a few metres at cruise, and
    each constraint that cannot break is left out too.
    ``neighbours``: the step's index of x (agent.maths.neighbours), built here if not given."""
    x = np.asarray(x, dtype=float)
    v = np.asarray(v, dtype=float)
    n, dim = x.shape
    latency = sigma if params.latency_s is None else params.latency_s
    react = sigma + params.lag_s
    a = limits.max_accel_mps2
    ds = params.safety_distance_m + MARGIN_M
    step = a * sigma if step_mps is None else max(step_mps, a * sigma)
    sense = math.inf if params.sense_radius_m is None else params.sense_radius_m

    # out to the reach at the swarm's velocity spread, then each pair within its own
    index = neighbours if neighbours is not None else NeighbourIndex(x)
    i, j, dist = index.pairs(pair_search_radius_m(v, params, limits, sigma, step_mps, index))
    v_i, v_j = v[i], v[j]
    keep = dist <= pair_reach_m(row_norm(v_i - v_j), params, limits, sigma, step_mps)
    i, j, v_i, v_j = i[keep], j[keep], v_i[keep], v_j[keep]
    dp = (x[i] + latency * v_i) - (x[j] + latency * v_j)
    gap = row_norm(dp)
    e = np.divide(dp, gap[:, None], out=np.zeros_like(dp), where=gap[:, None] > 1e-12)  # unit(dp)
    along_i, along_j = row_dot(e, v_i), row_dot(e, v_j)
    h = max_closing_speed(gap - ds, a, react) + (along_i - along_j)
    take = np.where(h > 0, params.share * h, h)  # halves of the slack, all of a deficit
    # e.(w - v) >= -take cannot break for a w within the step of v when take >= step
    binds = take < step * (1.0 + 1e-9) + 1e-9
    i, j, e, take = i[binds], j[binds], e[binds], take[binds]
    # i: e.w_i >= e.v_i - take; j (normal -e): -e.w_j >= -e.v_j - take
    owner = [i, j]
    normal = [e, -e]
    bound = [along_i[binds] - take, -along_j[binds] - take]

    o_pos = np.asarray(obstacle_pos, dtype=float).reshape(-1, dim)
    if len(o_pos):
        o_vel = np.asarray(obstacle_vel, dtype=float).reshape(o_pos.shape)
        o_rad = np.broadcast_to(np.asarray(obstacle_radius, dtype=float), (len(o_pos),))
        fastest = float(row_norm(v).max(initial=0.0))
        centre = row_norm(x[:, None, :] - o_pos[None])
        o_speed = row_norm(o_vel)
        reach = ds / 2 + _reach_m(fastest + o_speed + step, a, react, latency, fastest + o_speed)
        ui, oi = np.nonzero((centre - o_rad[None] < np.minimum(sense, reach)[None]))
        dp = (x[ui] + latency * v[ui]) - (o_pos[oi] + latency * o_vel[oi])
        e = unit(dp)
        gap = row_norm(dp) - (o_rad[oi] + ds / 2)
        h = max_closing_speed(gap, a, react) + row_dot(e, (v[ui] - o_vel[oi]))
        binds = h < step * (1.0 + 1e-9) + 1e-9
        ui, e, h = ui[binds], e[binds], h[binds]
        owner.append(ui)
        normal.append(e)
        bound.append(row_dot(e, v[ui]) - h)
    return Constraints(np.concatenate(owner).astype(int), np.concatenate(normal).reshape(-1, dim),
                       np.concatenate(bound))


@functools.lru_cache(maxsize=None)
def _combos(k: int, dim: int) -> tuple[np.ndarray, ...]:
    out = []
    for m in range(0, min(k, dim) + 1):
        combos = list(itertools.combinations(range(k), m))
        out.append(np.array(combos, dtype=int).reshape(len(combos), m))
    return tuple(out)


def _solve_working_set(w0, centre, cap, normal, bound, member):
    """Exact min ||w - w0||^2 s.t. normal[r, k].w >= bound[r, k] for the k with member[r, k]
    (R rows, padded to K) and ||w - centre[r]|| <= cap. Returns (w (R, dim), found (R,) bool).

    The optimum is the nearest point of some face: an affine set {w: N_S w = b_S} (|S| <= dim)
    or its intersection with the sphere. Each face's nearest point has a closed form (the
    projection of w0 onto the affine set; on the sphere, the circle about the projection of
    the centre through it), so the nearest feasible candidate of all faces is the optimum.
    """
    r, k, dim = normal.shape
    best = np.full(r, np.inf)
    w_best = np.array(w0, dtype=float)
    for combo in _combos(k, dim):
        m = combo.shape[1]
        nc = normal[:, combo]  # (R, S, m, dim)
        usable = member[:, combo].all(axis=2)  # (R, S)
        bc = bound[:, combo]
        if m == 0:
            def project(y):  # the whole space: y itself
                return y[:, None, :]
        elif m == 1:  # one plane: lambda = (b - n.y) / n.n, without a batched solve
            gram = np.einsum("rsmd,rsmd->rsm", nc, nc)  # (R, S, 1)
            usable &= gram[..., 0] > 1e-10
            gram = np.where(usable[..., None], gram, 1.0)

            def project(y):
                lam = (bc - np.einsum("rsmd,rd->rsm", nc, y)) / gram
                return y[:, None, :] + lam * nc[:, :, 0, :]
        else:
            gram = nc @ np.swapaxes(nc, 2, 3)  # (R, S, m, m)
            usable &= np.abs(np.linalg.det(gram)) > 1e-10
            gram = np.where(usable[..., None, None], gram, np.eye(m))

            def project(y):  # y (R, dim) onto each combo's affine set -> (R, S, dim)
                lam = np.linalg.solve(gram, (bc - np.einsum("rsmd,rd->rsm", nc, y))[..., None])[..., 0]
                return y[:, None, :] + np.einsum("rsm,rsmd->rsd", lam, nc)

        flat = project(w0)  # (R, S, dim) for every m (m = 0 has the one empty combo)
        q = project(centre)
        off = q - centre[:, None, :]
        rho2 = cap ** 2 - row_dot(off, off)
        on_sphere = q + np.sqrt(np.maximum(rho2, 0.0))[..., None] * unit(flat - q)
        # both kinds of candidate at once, the flat ones first (a tie keeps the flat one)
        w = np.concatenate([flat, on_sphere], axis=1)
        ok = np.concatenate([usable, usable & (rho2 >= 0)], axis=1)
        slack = np.einsum("rkd,rsd->rsk", normal, w) - bound[:, None, :]
        inside = row_norm(w - centre[:, None, :]) <= cap * (1 + 1e-12)
        ok = ok & inside & ((slack >= -FEASIBLE_TOL) | ~member[:, None, :]).all(axis=2)
        move = w - w0[:, None, :]
        dist = np.where(ok, row_dot(move, move), np.inf)
        s = np.argmin(dist, axis=1)
        d = dist[np.arange(r), s]
        better = d < best
        best = np.where(better, d, best)
        w_best[better] = w[better, s[better]]
    return w_best, np.isfinite(best)


def _padded(rows: np.ndarray, owner: np.ndarray, values: list[np.ndarray]):
    """Group constraint rows by owner into (R, K) arrays (R = len(rows), rows[r] the owner)."""
    where = np.full(owner.max(initial=-1) + 1 if len(owner) else 0, -1)
    where[rows] = np.arange(len(rows))
    slot_all = where[owner]  # -1 for the constraints of other rows
    keep = np.flatnonzero(slot_all >= 0)
    slot_of = slot_all[keep]
    order = np.argsort(slot_of, kind="stable")
    keep, slot_of = keep[order], slot_of[order]
    starts = np.searchsorted(slot_of, np.arange(len(rows)))
    rank = np.arange(len(keep)) - starts[slot_of]
    k = int(rank.max()) + 1 if len(rank) else 1
    mask = np.zeros((len(rows), k), dtype=bool)
    mask[slot_of, rank] = True
    out = []
    for val in values:
        arr = np.zeros((len(rows), k) + val.shape[1:])
        arr[slot_of, rank] = val[keep]
        out.append(arr)
    return mask, out, (slot_of, rank, keep)


def solve_halfspace_qp(w0, cons: Constraints, centre, cap: float):
    """Per owner row of w0 (N, dim): the nearest w within ``cap`` of ``centre`` (N, dim) with
    every own constraint holding, by the exact active set of the module docstring. Returns
    (w, solved (N,) bool, changed (N,) bool); rows w0 already satisfies come back bitwise."""
    w0 = np.asarray(w0, dtype=float)
    centre = np.asarray(centre, dtype=float)
    n = len(w0)
    slack0 = row_dot(cons.normal, w0[cons.owner]) - cons.bound
    violated = slack0 < 0
    changed = np.zeros(n, dtype=bool)
    out = w0.copy()
    solved = np.ones(n, dtype=bool)
    if not violated.any():  # (mostly, in an agent's step: a few cheap calls fewer)
        return out, solved, changed
    changed[cons.owner[violated]] = True
    rows = np.flatnonzero(changed)
    mask, (normal, bound), (slot_of, rank, keep) = _padded(rows, cons.owner, [cons.normal, cons.bound])
    member = np.zeros_like(mask)
    member[slot_of, rank] = violated[keep]
    active = np.arange(len(rows))
    w = w0[rows].copy()
    found = np.ones(len(rows), dtype=bool)
    while len(active):
        # the working set only, compacted to its own width (the subsets grow as K^dim)
        mem, nrm, bnd = member[active], normal[active], bound[active]  # (each row gathered once)
        order = np.argsort(~mem, axis=1, kind="stable")
        width = max(int(mem.sum(axis=1).max()), 1)
        pick = order[:, :width]
        take = np.take_along_axis
        w_a, ok = _solve_working_set(w0[rows[active]], centre[rows[active]], cap,
                                     take(nrm, pick[..., None], axis=1), take(bnd, pick, axis=1),
                                     take(mem, pick, axis=1))
        w[active], found[active] = w_a, ok
        slack = np.einsum("rkd,rd->rk", nrm, w_a) - bnd
        new = mask[active] & ~mem & (slack < -FEASIBLE_TOL) & ok[:, None]
        member[active] |= new
        active = active[new.any(axis=1)]
    out[rows] = w
    solved[rows] = found
    return out, solved, changed


def shield(x, v, v_cmd, obstacle_pos, obstacle_vel, obstacle_radius, params: ShieldParams,
           limits: VehicleLimits, sigma: float, neighbours: NeighbourIndex | None = None) -> ShieldResult:
    """The command v_cmd (N, dim) of Algorithm 1 made safe (module docstring). Row i depends
    only on UAV i and what it senses, so an agent's local call gives its row of the full one.
    ``neighbours``: the step's index of x (the one control_step used), built here if not given."""
    x = np.asarray(x, dtype=float)
    v = np.asarray(v, dtype=float)
    v_cmd = np.asarray(v_cmd, dtype=float)
    step_cap = limits.max_accel_mps2 * sigma
    change = float(row_norm(v_cmd - v).max(initial=0.0))
    cons = barrier_constraints(x, v, obstacle_pos, obstacle_vel, obstacle_radius, params, limits, sigma,
                               step_mps=change, neighbours=neighbours)
    w, solved, changed = solve_halfspace_qp(v_cmd, cons, v, step_cap)
    if not changed.any():
        return ShieldResult(v_cmd, changed, np.zeros(len(x), dtype=bool))
    rows = np.flatnonzero(changed)
    w[rows] = clamp_velocity(v[rows], w[rows], sigma, limits, x[rows])
    mine = changed[cons.owner]  # from here on only the changed UAVs' constraints are read
    cons = Constraints(cons.owner[mine], cons.normal[mine], cons.bound[mine])
    slack = row_dot(cons.normal, w[cons.owner]) - cons.bound
    broken = np.zeros(len(x), dtype=bool)
    broken[cons.owner[slack < -FEASIBLE_TOL]] = True
    infeasible = changed & (~solved | broken)
    if infeasible.any():
        # brake: towards the full step along the violated constraints' normals (weighted by how
        # much holding the current velocity would violate each), moving towards nothing sensed
        # faster than now (e.(w - v) >= min(need, 0): always feasible, w = v meets it), so
        # that the other UAV of each pair, meeting its own constraint, keeps the pair apart
        # (only the braking UAVs' constraints: the other rows of target are never read)
        keep = infeasible[cons.owner]
        owner, normal, bound = cons.owner[keep], cons.normal[keep], cons.bound[keep]
        held = row_dot(normal, v[owner])
        hold, late = held - bound, slack[keep]
        weight = np.where(hold < 0, -hold, 0.0) + np.where(late < 0, -late, 0.0) * 1e-6
        target = v + step_cap * unit(sum_rows_by(owner, normal * weight[:, None], len(v)))
        relaxed = Constraints(owner, normal, np.minimum(bound, held))
        brake, _, _ = solve_halfspace_qp(target, relaxed, v, step_cap)
        rows = np.flatnonzero(infeasible)
        w[rows] = clamp_velocity(v[rows], brake[rows], sigma, limits, x[rows])
    out = np.where(changed[:, None], w, v_cmd)
    return ShieldResult(out, changed, infeasible)
