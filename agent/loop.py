"""One control step of an agent: step k of the synchronous step, as a pure computation.

:class:`ControlStep` turns (configuration, slot k, own state x_i(k) in the swarm frame, neighbour
table, obstacles) into a velocity setpoint, following docs/architecture.md:

1. neighbours: the UAVs the topology row names whose state of slot k (agent.slots: published
   at t_k, moved on to t_k) has come in by the time the step is computed, t_k + delta, and
   whose link the link model lets through (loss, bursts, Assumption-1 schedule, range). A
   neighbour whose slot-k state is not in is absent from the step (counted ``late``; ``stale``
   when nothing was heard from it for ``stale_after_periods``): the paper's switching topology,
   never an older state moved on.
2. rows for the maths: this UAV at row 0, the neighbours after with their W weights (a star
   around row 0), plus every other armed UAV within the sensing radius with weight 0 (the
   avoidance controller's projection and repulsion terms sense UAVs, they do not talk to
   them): at their slot-k states, else at their newest moved on to t_k (counted), and silent
   ones at rest where they last were. Row 0 of :func:`agent.maths.algorithm1.control_step` on
   these arrays is this UAV's row of the full-swarm step.
3. obstacles: intruder tracks (extrapolated from their stamp to t_k) and ADS-B traffic within
   the sensing range.
4. Algorithm 1 (formation (12) or avoidance (17), with hysteresis), plus the virtual route
   leader's pull in formation mode (with no route, a leader at rest: velocity only); v_cmd =
   v + sigma u (within CATCH_UP_MPS of the leader's velocity in formation mode) clamped to the
   vehicle's limits.
5. the safety shield (agent.maths.shield, unless the avoidance setting turns it off): v_cmd
   changed as little as possible so that no pair of UAVs, nor a UAV and an intruder, can come
   closer than the safety distance, counted and flagged when it acts.

No clock, no I/O: the app passes the slot and ``now_s`` (``time.time()``) and does the
sending, so the step is tested with an injected clock.

Link-model slots: slot k of the link model covers simulated seconds [k, k+1) x slot length
counted from the links setting's revision time; it is evaluated at the middle of the control
slot, t_k + T/2, so both ends of a link evaluate the same one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from agent.maths.algorithm1 import Obstacles, control_step
from agent.maths.geodesy import global_to_ned
from agent.maths.limits import clamp_velocity
from agent.maths.links import links_up
from agent.maths.shield import pair_reach_m, shield
from agent.maths.vectors import row_norm
from agent.neighbours import STALE_AFTER_PERIODS, NeighbourTable
from agent.route import leader_at
from agent.settings import ControllerConfig, leader_input
from agent.slots import SlotGrid
from agent.stats import AgentCounters, Rolling

#: An intruder track not refreshed for this many simulated seconds is forgotten (a ground
#: station that injects a track once lets the agents extrapolate it along its velocity).
INTRUDER_EXPIRE_S = 60.0


#: Fastest a UAV flies relative to the route leader in formation mode (m/s); avoiding (an
#: obstacle, or a neighbour too close) it may go faster. (12) far from the shape
#: saturates the acceleration for seconds: UAVs crossing the swarm to their slots at 5 m/s and
#: more met the ones there faster than a control period's latency and their lag let them stop.
CATCH_UP_MPS = 3.0

#: How far the commanded velocity reference may run ahead of the measured one (m/s).
VREF_MAX_LAG_MPS = 1.5


def _cap(vec: np.ndarray, cap: float) -> np.ndarray:
    norm = math.sqrt(vec.dot(vec))  # np.linalg.norm of a vector, without its wrapper
    return vec if norm <= cap else vec * (cap / norm)


def _lengths(rows: np.ndarray) -> np.ndarray:
    """np.linalg.norm(rows, axis=1) (the same sums in the same order), without its wrapper."""
    return np.sqrt(np.add.reduce(rows * rows, axis=1))


@dataclass(frozen=True)
class Obstacle:
    """An obstacle in the swarm frame at ``stamp_s`` (wall clock), moving at ``vel_ned_mps``."""

    pos_ned_m: np.ndarray
    vel_ned_mps: np.ndarray
    radius_m: float
    stamp_s: float


def adsb_obstacle(track, origin, own_down_m: float) -> Obstacle:
    """ADS-B traffic (agent.vehicle.adsb.AdsbTrack) as an obstacle; without a valid altitude
    it is assumed at this UAV's own altitude (the cautious reading)."""
    alt = track.alt_m if math.isfinite(track.alt_m) else origin[2] - own_down_m
    pos = global_to_ned(track.lat_deg, track.lon_deg, alt, origin)
    return Obstacle(pos, np.asarray(track.vel_ned_mps, dtype=float), 0.0, track.stamp_s)


@dataclass(frozen=True, eq=False)
class StepOutput:
    """What one control step decided."""

    vel_ned_mps: np.ndarray  # (3,) velocity setpoint
    alt_m: float | None  # AMSL altitude to hold (2-D formations), None in 3-D
    avoid: bool
    neighbours: tuple[int, ...]  # ids whose states went into the step through a live link
    u: np.ndarray  # (dim,) controller output before the limits
    shielded: bool = False  # the safety shield changed Algorithm 1's command
    shield_infeasible: bool = False  # ... and could not meet its constraints: it braked


FLYING_MODES = ("formation", "avoid")


class ControlStep:
    """Per-agent state carried between steps (hysteresis, noise stream) and its statistics."""

    def __init__(self, own_id: int, speedup: float = 1.0, *, seed: int = 0,
                 stale_after_periods: float = STALE_AFTER_PERIODS) -> None:
        if not (math.isfinite(speedup) and speedup > 0):
            raise ValueError(f"speedup must be > 0, got {speedup}")
        self.own_id = own_id
        self.speedup = speedup
        self.stale_after_periods = stale_after_periods
        self.rng = np.random.default_rng([seed, own_id])
        self.avoiding = False
        self.v_ref: np.ndarray | None = None  # the velocity commanded at the last step
        self.counters = AgentCounters()
        self.neighbour_age_s = Rolling()
        self._of_config: tuple = (None,)  # (configuration, its grid, delay, linked ids)
        self._shield_params: tuple = (None,)  # the shield's parameters for (setting, latency)

    def period_s(self, cfg: ControllerConfig) -> float:
        """Control period in wall seconds."""
        return cfg.sigma_s / self.speedup

    def sim_time(self, now_s: float, epoch_s: float) -> float:
        """Simulated seconds at wall time ``now_s`` on a clock that read ``epoch_s`` at ``epoch_s``."""
        return epoch_s + (now_s - epoch_s) * self.speedup

    def link_slot(self, cfg: ControllerConfig, now_s: float) -> int:
        """The link model's slot at wall time ``now_s``."""
        return math.floor((now_s - cfg.links_epoch_s) * self.speedup / cfg.slot_length_s)

    def leader(self, cfg: ControllerConfig, now_s: float):
        """The route leader's (position, velocity) in the formation's dimension, or None.

        A ``pause`` flight command newer than the route freezes the leader where it was at the
        pause; the following ``start`` resumes the route's timetable (the swarm catches up).
        """
        route = cfg.route
        if route is None:
            return None
        t = now_s
        if cfg.flight is not None and cfg.flight.action == "pause" and cfg.flight.applies_to(self.own_id):
            pause_s = cfg.flight.revision * 1e-9
            if pause_s > route.start_s:
                t = min(t, pause_s)
        pos, vel = leader_at(route, self.sim_time(t, route.start_s))
        frozen = t < now_s
        dim = cfg.dim
        return pos[:dim], (np.zeros(dim) if frozen else vel[:dim])

    def grid(self, cfg: ControllerConfig) -> SlotGrid:
        """The synchronous step's slots (agent.slots), as every agent of the swarm has them."""
        return SlotGrid(cfg.step_epoch_s, self.period_s(cfg), cfg.step_delay_fraction)

    def delay_slots(self, cfg: ControllerConfig) -> int:
        """An added link delay (simulated seconds) in whole control periods, rounded up: step k
        uses the neighbours' states of slot k minus this."""
        return math.ceil(cfg.links.delay_s / cfg.sigma_s - 1e-9) if cfg.links.delay_s > 0 else 0

    def step(self, cfg: ControllerConfig, k: int, now_s: float, pos_ned_m, vel_ned_mps,
             table: NeighbourTable, obstacles: list[Obstacle] = (),
             hold_alt_m: float | None = None) -> StepOutput:
        """Step ``k`` of the synchronous step, computed at wall time ``now_s`` (its t_k + delta).

        ``pos_ned_m``, ``vel_ned_mps``: this UAV's x_i(k), v_i(k), the state it published for
        slot k. ``cfg`` must be able to fly formation. ``hold_alt_m``: the AMSL altitude a 2-D
        formation keeps when the formation setting gives none.
        """
        assert cfg.can_fly_formation
        dim, n, row = cfg.dim, cfg.n, cfg.row
        if self._of_config[0] is not cfg:  # once per setting, not once per step
            self._of_config = (cfg, self.grid(cfg), self.delay_slots(cfg),
                               [j for j in np.flatnonzero(cfg.w[row]) + 1])
        _, grid, delay_slots, linked = self._of_config
        t_k = grid.start_s(k)
        pos3 = np.asarray(pos_ned_m, dtype=float)
        vel3 = np.asarray(vel_ned_mps, dtype=float)
        x0 = pos3[:dim]
        v0 = self._own_velocity(vel3[:dim])
        stale_s = self.stale_after_periods * grid.period_s
        profile = cfg.links

        # The neighbours' states of the step's slot, and nothing else: with an added link
        # delay, those of the slot that many periods back.
        of_slot, heard, silent = (
            {j: got for j, got in view.items() if 1 <= j <= n}
            for view in table.step_view(k - delay_slots, now_s, stale_s))
        w_row = cfg.w[row]
        # Consensus (12) only with UAVs that fly the formation: a grounded, rebooted or
        # holding UAV would drag the whole swarm to it, and so would one whose agent has lost
        # its vehicle (unhealthy: the position it reports may be the last one before the link
        # went, or the first of a rebooted vehicle on the ground). They are still sensed below.
        candidates = [j for j in linked if j in of_slot and of_slot[j].state.armed
                      and of_slot[j].state.healthy and of_slot[j].state.mode in FLYING_MODES]
        cut_off = bool(linked) and not any(j in heard for j in linked)
        for j in linked:
            if j not in of_slot:
                c = self.counters.link(j)
                if j in heard:
                    c.late += 1  # it speaks, but its state of this slot was not in by t_k + delta
                else:
                    c.stale += 1
        up_ids: list[int] = []
        if candidates:
            pos_c = np.array([np.asarray(of_slot[j].state.pos_ned_m)[:dim] for j in candidates])
            dist = _lengths(pos_c - x0)
            up = links_up(profile, np.full(len(candidates), self.own_id), np.array(candidates),
                          self.link_slot(cfg, t_k + 0.5 * grid.period_s), dist)
            far = dist > profile.range_m if profile.range_m is not None else np.zeros(len(dist), bool)
            for j, is_up, is_far in zip(candidates, up, far):
                c = self.counters.link(j)
                if is_up:
                    c.used += 1
                    up_ids.append(j)
                    self.neighbour_age_s.add(of_slot[j].age_s)
                elif is_far:
                    c.out_of_range += 1
                else:
                    c.dropped += 1

        # Sensing (the projection and repulsion terms of (17)) is of bodies, not messages:
        # every UAV is sensed at its slot-k position where that came in, else at its newest
        # one moved on to t_k along its velocity (counted when used: a state of another slot).
        # A UAV gone silent while flying (its agent died, froze or lost the bus) is still
        # there: its autopilot brakes and holds when setpoints stop. It is sensed where it
        # last said it was, at rest, until it speaks again.
        bodies = {**heard, **silent, **{j: fr.state for j, fr in of_slot.items()}}
        # One array of the bodies' positions and velocities at t_k (rows in ``bodies`` order):
        # a numpy call per UAV here made the step's cost grow with the swarm.
        body_ids = list(bodies)
        states = list(bodies.values())
        pos_b = np.array([st.pos_ned_m for st in states], dtype=float).reshape(-1, 3)[:, :dim]
        vel_b = np.array([st.vel_ned_mps for st in states], dtype=float).reshape(-1, 3)[:, :dim]
        if len(of_slot) < len(body_ids):  # (all of slot k: nothing to stop or move on)
            in_slot = np.array([j in of_slot for j in body_ids], dtype=bool)
            quiet = np.array([j in silent for j in body_ids], dtype=bool) & ~in_slot
            vel_b[quiet] = 0.0
            moved = ~in_slot & ~quiet
            if moved.any():
                dt_s = np.array([t_k - st.stamp_s for st, m in zip(states, moved) if m])
                pos_b[moved] = pos_b[moved] + vel_b[moved] * dt_s[:, None] * self.speedup
        sense_r = cfg.avoidance.sense_radius_m
        # A disarmed UAV stands on the ground: in a 2-D formation it would look like one in
        # the way, right under the V, and push its neighbours about.
        near = _lengths(pos_b - x0) <= sense_r if body_ids else np.zeros(0, bool)
        used = set(up_ids)
        sensed = [j for j, st, close in zip(body_ids, states, near)
                  if close and st.armed and j not in used]
        self.counters.other_slot_states += sum(j not in of_slot and j not in silent for j in sensed)
        ids = [self.own_id, *up_ids, *sorted(sensed)]
        row_of = {j: r for r, j in enumerate(body_ids)}
        rows = np.array([row_of[j] for j in ids[1:]], dtype=int)
        x = np.concatenate([x0[None], pos_b[rows]])
        v = np.concatenate([v0[None], vel_b[rows]])
        f = cfg.offsets_m[np.array(ids) - 1]
        w = np.zeros((len(ids), len(ids)))
        for col, j in enumerate(up_ids, start=1):
            w[0, col] = w[col, 0] = w_row[j - 1]
        prev = np.zeros(len(ids), dtype=bool)
        prev[0] = self.avoiding

        sensed_obstacles = self._obstacles(cfg, t_k, x0, obstacles)
        res = control_step(x, v, f, w, prev, sensed_obstacles,
                           cfg.gains, cfg.avoidance, None, cfg.sigma_s, self.rng)
        self.avoiding = bool(res.avoid[0])
        u = res.u[0].copy()
        # Without a route the leader is at rest wherever this UAV's slot is: a pull on the
        # velocity only. (12) alone keeps the swarm's mean velocity, and any push that is not
        # shared by all (an avoidance, a UAV that left) sets the whole V drifting off.
        leader = self.leader(cfg, t_k) or (x0 - cfg.offsets_m[row], np.zeros(dim))
        if not self.avoiding:
            u += leader_input(cfg, x0, v0, *leader)
            v_next = leader[1] + _cap(v0 + cfg.sigma_s * u - leader[1], CATCH_UP_MPS)
            if cut_off and cfg.route is None:
                # Nothing heard from any neighbour (not a link-model drop: their states are
                # stale): stop and hold here, as on a lost link, rather than coast on for the
                # leader at rest's slow pull (13 s at the paper's gains) into where the others
                # were last seen.
                v_next = np.zeros(dim)
        else:
            v_next = v0 + cfg.sigma_s * u
        v_cmd = clamp_velocity(v0[None], v_next[None], cfg.sigma_s, cfg.limits, x0[None])[0]
        held = infeasible = False
        if cfg.shield is not None:
            armed = np.array(sorted(row_of[j] for j, st in zip(body_ids, states) if st.armed), dtype=int)
            # the command flies from now on: positions predicted that far past t_k (delta, or
            # more when the step ran late), in vehicle seconds
            ahead_s = max(grid.delta_s, now_s - t_k) * self.speedup
            v_cmd, held, infeasible = self._shield(cfg, x0, v0, v_cmd, pos_b[armed], vel_b[armed],
                                                   sensed_obstacles, ahead_s)
        self.v_ref = v_cmd

        vel = v_cmd if dim == 3 else np.array([v_cmd[0], v_cmd[1], 0.0])
        alt = None
        if dim == 2:
            alt = hold_alt_m if cfg.formation_alt_m is None else cfg.origin[2] + cfg.formation_alt_m
        return StepOutput(vel, alt, self.avoiding, tuple(up_ids), u, held, infeasible)

    def _shield(self, cfg: ControllerConfig, x0, v0, v_cmd, others_pos, others_vel,
                obstacles: Obstacles, ahead_s: float) -> tuple[np.ndarray, bool, bool]:
        """Row 0 of agent.maths.shield over this UAV and every armed UAV it knows of (their
        states of t_k): the command made safe, whether the shield changed it, and whether it
        had to brake. ``ahead_s``: how long after t_k the command starts to fly (vehicle s).

        Only the UAVs near enough for a pair with this one to bind go in, by the shield's own
        test (its kept pairs, agent.maths.shield.barrier_constraints): row 0 does not depend
        on the others' pairs, and every armed UAV of a large swarm made the step O(N)."""
        if self._shield_params[0] != (cfg.shield, ahead_s):  # (a replace checks every field)
            self._shield_params = ((cfg.shield, ahead_s), replace(cfg.shield, latency_s=ahead_s))
        params = self._shield_params[1]
        change_mps = float(row_norm((v_cmd - v0)[None])[0])  # the others' commands are their v
        gap = x0 - others_pos
        near = np.sqrt(np.einsum("ij,ij->i", gap, gap)) <= pair_reach_m(
            row_norm(v0 - others_vel), params, cfg.limits, cfg.sigma_s, change_mps)
        if not near.any() and not len(obstacles.pos_m):
            return v_cmd, False, False  # no constraint: what the shield gives back unchanged
        x = np.concatenate([x0[None], others_pos[near]])
        v = np.concatenate([v0[None], others_vel[near]])
        cmd = v.copy()
        cmd[0] = v_cmd  # the others' commands do not enter row 0
        res = shield(x, v, cmd, obstacles.pos_m, obstacles.vel_mps, obstacles.radius_m, params,
                     cfg.limits, cfg.sigma_s)
        held, infeasible = bool(res.intervened[0]), bool(res.infeasible[0])
        self.counters.shield_interventions += held
        self.counters.shield_infeasible_steps += infeasible
        return res.v_cmd[0], held, infeasible

    def _own_velocity(self, measured: np.ndarray) -> np.ndarray:
        """This UAV's v(t) for the step: the velocity it commanded last step (the paper's
        v_i(t) of (1)), kept within VREF_MAX_LAG_MPS of the measured one.

        A multirotor follows a velocity setpoint with a lag; integrating v + sigma u from the
        measured velocity would lose that lag's worth of every step's change (the vehicle never
        quite gets the acceleration asked for), making the loop softer than the model and the
        avoidance slower to react. Clipping to the measured velocity keeps a vehicle that cannot
        follow (wind, a limit, a mode change) from winding the reference up.
        """
        if self.v_ref is None or len(self.v_ref) != len(measured):
            return measured
        return measured + _cap(self.v_ref - measured, VREF_MAX_LAG_MPS)

    def reset(self) -> None:
        """Forget the last command (the vehicle left velocity control)."""
        self.v_ref = None
        self.avoiding = False

    def _obstacles(self, cfg: ControllerConfig, now_s: float, x0: np.ndarray,
                   obstacles: list[Obstacle]) -> Obstacles:
        dim = cfg.dim
        keep_p, keep_v, keep_r = [], [], []
        for ob in obstacles:
            age_sim = max(0.0, now_s - ob.stamp_s) * self.speedup
            if age_sim > INTRUDER_EXPIRE_S:
                continue
            pos = (ob.pos_ned_m + ob.vel_ned_mps * age_sim)[:dim]
            surface = np.linalg.norm(pos - x0) - ob.radius_m
            if cfg.sensing_range_m is not None and surface > cfg.sensing_range_m:
                continue
            keep_p.append(pos)
            keep_v.append(ob.vel_ned_mps[:dim])
            keep_r.append(ob.radius_m)
        if not keep_p:
            return Obstacles.none(dim)
        return Obstacles(np.array(keep_p), np.array(keep_v), np.array(keep_r))
