"""One control step of an agent, as a pure computation over what it knows at that instant.

:class:`ControlStep` turns (configuration, own state in the swarm frame, neighbour table,
obstacles, the time) into a velocity setpoint, following docs/architecture.md:

1. neighbours: the UAVs the topology row names, whose states are fresh (within
   ``stale_after_periods`` control periods, after the link's added delay) and whose link the
   link model lets through at this slot (loss, bursts, Assumption-1 schedule, range); each
   outcome is counted per link.
2. rows for the maths (neighbours' positions moved on along their velocity by the age of
   their state, so a period-old state does not hide metres of motion): this UAV at row 0, the neighbours after with their W weights (a star
   around row 0), plus every other armed UAV within the sensing radius with weight 0 (the
   avoidance controller's projection and repulsion terms sense UAVs, they do not talk to
   them): fresh ones, and silent ones at rest where they last were. Row 0 of :func:`agent.maths.algorithm1.control_step` on these arrays is this UAV's
   row of the full-swarm step.
3. obstacles: intruder tracks (extrapolated from their stamp) and ADS-B traffic within the
   sensing range.
4. Algorithm 1 (formation (12) or avoidance (17), with hysteresis), plus the virtual route
   leader's pull in formation mode (with no route, a leader at rest: velocity only); v_cmd =
   v + sigma u (within CATCH_UP_MPS of the leader's velocity in formation mode) clamped to the
   vehicle's limits.

No clock, no I/O: the app passes ``now_s`` (``time.time()``) and does the sending, so the
step is tested with an injected clock.

Slots: the link model's slot k covers simulated seconds [k, k+1) x slot length counted from
the links setting's revision time; every agent of a run shares the wall clock and the
speedup, so both ends of a link evaluate the same slot (to within one control period's
scheduling jitter at a slot boundary).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from agent.maths.algorithm1 import Obstacles, control_step
from agent.maths.geodesy import global_to_ned
from agent.maths.limits import clamp_velocity
from agent.maths.links import links_up
from agent.neighbours import STALE_AFTER_PERIODS, NeighbourTable
from agent.route import leader_at
from agent.settings import ControllerConfig, leader_input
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
    norm = float(np.linalg.norm(vec))
    return vec if norm <= cap else vec * (cap / norm)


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

    def period_s(self, cfg: ControllerConfig) -> float:
        """Control period in wall seconds."""
        return cfg.sigma_s / self.speedup

    def sim_time(self, now_s: float, epoch_s: float) -> float:
        """Simulated seconds at wall time ``now_s`` on a clock that read ``epoch_s`` at ``epoch_s``."""
        return epoch_s + (now_s - epoch_s) * self.speedup

    def slot(self, cfg: ControllerConfig, now_s: float) -> int:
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

    def step(self, cfg: ControllerConfig, now_s: float, pos_ned_m, vel_ned_mps,
             table: NeighbourTable, obstacles: list[Obstacle] = (),
             hold_alt_m: float | None = None) -> StepOutput:
        """One control step at wall time ``now_s``. ``cfg`` must be able to fly formation.

        ``hold_alt_m``: the AMSL altitude a 2-D formation keeps when the formation setting
        gives none.
        """
        assert cfg.can_fly_formation
        dim, n, row = cfg.dim, cfg.n, cfg.row
        pos3 = np.asarray(pos_ned_m, dtype=float)
        vel3 = np.asarray(vel_ned_mps, dtype=float)
        x0 = pos3[:dim]
        v0 = self._own_velocity(vel3[:dim])
        period = self.period_s(cfg)
        profile = cfg.links

        delay_wall_s = profile.delay_s / self.speedup
        fresh = {f.uav_id: f for f in table.fresh(now_s, self.stale_after_periods * period, delay_wall_s)
                 if 1 <= f.uav_id <= n}
        # Dead reckoning over the bus latency: a neighbour's state is up to a period old, and
        # at avoidance speeds that is metres. An added link delay stays a delay. A neighbour
        # that says where it is heading (its velocity setpoint) is taken to be flying that
        # velocity by now, half way there on average since its state: one braking hard in
        # front is seen braking a period and a vehicle lag sooner.
        vel_now = {j: np.asarray(fr.state.vel_ned_mps if fr.state.cmd_vel_ned_mps is None
                                 else fr.state.cmd_vel_ned_mps)[:dim] for j, fr in fresh.items()}
        pos_now = {j: (np.asarray(fr.state.pos_ned_m)[:dim]
                       + 0.5 * (np.asarray(fr.state.vel_ned_mps)[:dim] + vel_now[j])
                       * max(0.0, fr.age_s - delay_wall_s) * self.speedup) for j, fr in fresh.items()}
        w_row = cfg.w[row]
        linked = [j for j in np.flatnonzero(w_row) + 1]
        # Consensus (12) only with UAVs that fly the formation: a grounded, rebooted or
        # holding UAV would drag the whole swarm to it, and so would one whose agent has lost
        # its vehicle (unhealthy: the position it reports may be the last one before the link
        # went, or the first of a rebooted vehicle on the ground). They are still sensed below.
        candidates = [j for j in linked if j in fresh and fresh[j].state.armed and fresh[j].state.healthy
                      and fresh[j].state.mode in FLYING_MODES]
        cut_off = bool(linked) and not any(j in fresh for j in linked)
        for j in linked:
            if j not in fresh:
                self.counters.link(j).stale += 1
        up_ids: list[int] = []
        if candidates:
            pos_c = np.array([pos_now[j] for j in candidates])
            dist = np.linalg.norm(pos_c - x0, axis=1)
            up = links_up(profile, np.full(len(candidates), self.own_id), np.array(candidates),
                          self.slot(cfg, now_s), dist)
            far = dist > profile.range_m if profile.range_m is not None else np.zeros(len(dist), bool)
            for j, is_up, is_far in zip(candidates, up, far):
                c = self.counters.link(j)
                if is_up:
                    c.used += 1
                    up_ids.append(j)
                    self.neighbour_age_s.add(fresh[j].age_s)
                elif is_far:
                    c.out_of_range += 1
                else:
                    c.dropped += 1

        sense_r = cfg.avoidance.sense_radius_m
        # A UAV gone silent while flying (its agent died, froze or lost the bus) is still
        # there: its autopilot brakes and holds when setpoints stop. It is sensed where it
        # last said it was, at rest, until it speaks again.
        for fr in table.silent(now_s, self.stale_after_periods * period):
            if 1 <= fr.uav_id <= n and fr.uav_id not in fresh:
                fresh[fr.uav_id] = fr
                pos_now[fr.uav_id] = np.asarray(fr.state.pos_ned_m)[:dim]
                vel_now[fr.uav_id] = np.zeros(dim)
        # A disarmed UAV stands on the ground: in a 2-D formation it would look like one in
        # the way, right under the V, and push its neighbours about.
        sensed = [j for j in fresh if j not in up_ids and fresh[j].state.armed
                  and np.linalg.norm(pos_now[j] - x0) <= sense_r]
        ids = [self.own_id, *up_ids, *sorted(sensed)]
        x = np.vstack([x0] + [pos_now[j] for j in ids[1:]])
        v = np.vstack([v0] + [vel_now[j] for j in ids[1:]])
        f = cfg.offsets_m[np.array(ids) - 1]
        w = np.zeros((len(ids), len(ids)))
        for k, j in enumerate(up_ids, start=1):
            w[0, k] = w[k, 0] = w_row[j - 1]
        prev = np.zeros(len(ids), dtype=bool)
        prev[0] = self.avoiding

        res = control_step(x, v, f, w, prev, self._obstacles(cfg, now_s, x0, obstacles),
                           cfg.gains, cfg.avoidance, None, cfg.sigma_s, self.rng)
        self.avoiding = bool(res.avoid[0])
        u = res.u[0].copy()
        # Without a route the leader is at rest wherever this UAV's slot is: a pull on the
        # velocity only. (12) alone keeps the swarm's mean velocity, and any push that is not
        # shared by all (an avoidance, a UAV that left) sets the whole V drifting off.
        leader = self.leader(cfg, now_s) or (x0 - cfg.offsets_m[row], np.zeros(dim))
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
        self.v_ref = v_cmd

        if dim == 3:
            return StepOutput(v_cmd, None, self.avoiding, tuple(up_ids), u)
        alt = hold_alt_m
        if cfg.formation_alt_m is not None:
            alt = cfg.origin[2] + cfg.formation_alt_m
        return StepOutput(np.array([v_cmd[0], v_cmd[1], 0.0]), alt, self.avoiding, tuple(up_ids), u)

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
