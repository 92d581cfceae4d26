"""Flying a scenario against a running swarm, and measuring what happened.

The ground station's side of ``groundstation up --scenario``: it sends the scenario's settings
on the bus, commands takeoff, waits for the shape to form, sends the route, plays the intruder
tracks, waits for the shape to re-form and lands, while a ``FlightWatch`` fed by every UAV
state measures separations, intruder distances, collisions and controller modes. Each phase
waits on the UAV states (never a fixed sleep) up to the scenario's limit for it; a phase that
runs out of time is reported and the swarm is landed all the same. Separations measured on
the bus lag under load: ``groundstation up`` replaces them with the vehicles' own from the
recording (groundstation.separations) and keeps these as ``bus_*``.

Times in the summary are simulated seconds (wall seconds x speedup).
"""

from __future__ import annotations

import dataclasses
import math
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TextIO

import numpy as np

from agent.bus import payloads as pl
from agent.bus.session import SwarmBus
from agent.route import Route, leader_at
from agent.settings import DEFAULT_SIGMA_S
from groundstation.scenario import IntruderPlan, Scenario
from groundstation.status_table import swarm_figures
from groundstation.step_timing import step_timing

# A shape counts as formed once its error stays under the threshold this long (simulated s),
# so a UAV sweeping through its slot on the way does not count.
FORMED_HOLD_S = 2.0
# At altitude: within this of the takeoff altitude; landed: below this altitude and disarmed.
ALT_TOLERANCE_M = 1.0
LANDED_ALT_M = 0.5
# The watcher re-evaluates the phase (and moves intruders) at least this often, wall seconds.
TICK_WALL_S = 0.05
# Settings must be acknowledged (UavState.revisions) within this many wall seconds, and are
# published again this often until they are.
SETTINGS_TIMEOUT_WALL_S = 30.0
RESEND_WALL_S = 2.0


# A swarm found on the bus counts as complete once its members (ids 1..N) have not changed
# for this long (wall seconds): presence tokens of one swarm arrive within milliseconds.
SETTLE_WALL_S = 1.0


def find_uavs(bus: SwarmBus, expected: int | None, timeout_wall_s: float) -> int:
    """How many UAVs fly on ``bus``, from their presence tokens: N when UAVs 1..N are present.

    With ``expected``, until UAVs 1..expected are; without, until some are, with ids 1..N,
    and none has joined for SETTLE_WALL_S. GroundStationError after ``timeout_wall_s``,
    saying what was found.
    """
    from groundstation.errors import GroundStationError

    watcher = bus.watch_presence()
    deadline = time.monotonic() + timeout_wall_s

    def contiguous(members: frozenset[int]) -> bool:
        return bool(members) and members == frozenset(range(1, max(members) + 1))

    while True:
        members = watcher.members()
        remaining = deadline - time.monotonic()
        if expected is not None and set(range(1, expected + 1)) <= members:
            return expected
        if remaining <= 0:
            break
        changed = watcher.wait_for(lambda m, seen=members: m != seen, min(SETTLE_WALL_S, remaining))
        if expected is None and not changed and contiguous(members):
            return max(members)
    where = f"swarm {bus.swarm!r}"
    if not members:
        raise GroundStationError(f"no UAV on {where} after {timeout_wall_s:g} s (no agent's presence "
                                 "token): is the swarm running, and are --zenoh and --swarm its?")
    want = set(range(1, (expected or max(members)) + 1))
    raise GroundStationError(f"UAVs {sorted(members)} on {where}: a formation needs UAVs 1..{max(want)}, "
                             f"UAV(s) {sorted(want - members)} missing after {timeout_wall_s:g} s")


def swarm_speedup(bus: SwarmBus, timeout_wall_s: float) -> float:
    """The speedup the agents on ``bus`` run at: their control period is sigma / speedup
    (``UavStats.period_s``), sigma the swarm's gains (or the default). GroundStationError
    if no agent reports within ``timeout_wall_s``."""
    from groundstation.errors import GroundStationError

    periods: list[float] = []
    reported = threading.Event()

    def on_stats(stats: pl.UavStats, _recv_s: float) -> None:
        periods.append(stats.period_s)
        reported.set()

    bus.on_stats(on_stats)
    gains = bus.fetch_settings().get("gains")
    sigma_s = gains.sigma_s if gains is not None else DEFAULT_SIGMA_S
    if not reported.wait(timeout_wall_s):
        raise GroundStationError(f"no agent on swarm {bus.swarm!r} reported its stats within "
                                 f"{timeout_wall_s:g} s: cannot tell its speedup")
    return round(sigma_s / periods[0], 6)


class Every:
    """Calls ``action`` when at least ``period_s`` wall seconds passed since the last call;
    returns False so it can sit in front of a predicate with ``or``."""

    def __init__(self, period_s: float, action: Callable[[], object]):
        self.period_s = period_s
        self.action = action
        self._last = time.monotonic()

    def __call__(self) -> bool:
        if time.monotonic() - self._last >= self.period_s:
            self._last = time.monotonic()
            self.action()
        return False


class SimClock:
    """Simulated seconds since the run began: every process of a run shares ``speedup``.

    On the wall clock the bus stamps with (``time.time()``, docs/architecture.md), so a
    state's ``stamp_s`` converts too.
    """

    def __init__(self, speedup: float, wall=time.time):
        self.speedup = float(speedup)
        self._wall = wall
        self._t0 = wall()

    def now_s(self) -> float:
        return self.at(self._wall())

    def at(self, stamp_s: float) -> float:
        """Simulated time of a wall-clock stamp."""
        return (stamp_s - self._t0) * self.speedup


@dataclass
class FlightWatch:
    """Everything measured from the UAV states (thread-safe: fed on Zenoh threads)."""

    n: int
    offsets: np.ndarray
    collision_distance_m: float
    clock: SimClock
    # Separations are measured between states at most one control period apart (every agent
    # publishes once a period), the older one moved on to the newer one's stamp along its
    # velocity; older states (a dead agent's) are left out. Over a wider window that
    # extrapolation is metres off whenever UAVs brake or turn (a wall second at speedup 2
    # reported 0.5 m for a pair whose vehicles never came within 1.7 m).
    period_s: float = DEFAULT_SIGMA_S
    states: dict[int, pl.UavState] = field(default_factory=dict)
    stats: dict[int, pl.UavStats] = field(default_factory=dict)
    min_separation_m: float = math.inf
    min_intruder_distance_m: float = math.inf
    collisions: int = 0
    intruder_collisions: int = 0
    avoided_by: set[int] = field(default_factory=set)
    last_avoid_s: float | None = None
    route_t0_s: float | None = None  # simulated time the route (and intruder clock) began
    route: Route | None = None  # the route flown, on the same clock (aims the intruders)
    intruders: tuple[IntruderPlan, ...] = ()
    airborne: bool = False  # collisions count from takeoff on (homes are spaced anyway)
    present: set[int] = field(default_factory=set)  # UAV ids whose agents are on the bus
    placed: dict[str, IntruderPlan] = field(default_factory=dict)  # tracks with a start

    def __post_init__(self) -> None:
        self._cond = threading.Condition()
        self._close: set[tuple[int, int]] = set()
        self._close_intruder: set[tuple[int, str]] = set()

    # --- fed by the bus -----------------------------------------------------------------

    def on_state(self, state: pl.UavState, _recv_s: float) -> None:
        if state.id > self.n or state.pos_ned_m is None:  # the phases measure in the swarm frame
            return
        with self._cond:
            self.states[state.id] = state
            self._measure(state)
            self._cond.notify_all()

    def on_join(self, uav_id: int) -> None:
        with self._cond:
            self.present.add(uav_id)
            self._cond.notify_all()

    def on_leave(self, uav_id: int) -> None:
        with self._cond:
            self.present.discard(uav_id)

    def on_stats(self, stats: pl.UavStats, _recv_s: float) -> None:
        with self._cond:
            self.stats[stats.id] = stats

    def _measure(self, s: pl.UavState) -> None:
        now = self.clock.now_s()
        # avoidance from the route on is the intruder's doing (before it, UAVs may avoid
        # each other while the shape forms: that is not what the summary reports)
        if self.route_t0_s is not None and s.mode == "avoid":
            self.avoided_by.add(s.id)
        if self.route_t0_s is not None and any(st.mode == "avoid" for st in self.states.values()):
            self.last_avoid_s = now
        me = np.asarray(s.pos_ned_m)
        for other in self.states.values():
            dt_wall = s.stamp_s - other.stamp_s
            if other.id == s.id or abs(dt_wall) * self.clock.speedup > self.period_s:
                continue
            # both positions at this state's stamp: states of a swarm arrive a period apart
            there = (np.asarray(other.pos_ned_m)
                     + np.asarray(other.vel_ned_mps) * dt_wall * self.clock.speedup)
            d = float(np.linalg.norm(me - there))
            self.min_separation_m = min(self.min_separation_m, d)
            pair = (min(s.id, other.id), max(s.id, other.id))
            if self._entered(pair, d < self.collision_distance_m, self._close):
                self.collisions += 1
        for plan, pos in self.live_intruders(self.clock.at(s.stamp_s)):
            d = float(np.linalg.norm(me - pos)) - plan.radius_m  # to the intruder's surface
            self.min_intruder_distance_m = min(self.min_intruder_distance_m, d)
            if self._entered((s.id, plan.name), d < self.collision_distance_m,
                             self._close_intruder):
                self.collisions += 1
                self.intruder_collisions += 1

    def _entered(self, pair, close: bool, current: set) -> bool:
        """True when ``pair`` just came closer than the collision distance while airborne:
        one collision per approach, a pair counts again only after it has separated."""
        if not close:
            current.discard(pair)
            return False
        if pair in current:
            return False
        current.add(pair)
        return self.airborne

    # --- read by the phases -------------------------------------------------------------

    def place_intruders(self, now_s: float) -> list[IntruderPlan]:
        """Fix the start of every track due by now (aimed ones at the formation as it is);
        returns the ones placed by this call."""
        if self.route_t0_s is None:
            return []
        due = [p for p in self.intruders if p.name not in self.placed
               and now_s - self.route_t0_s >= p.start_s]
        if not due:
            return []
        states = self.snapshot()
        centre = np.mean([st.pos_ned_m for st in states.values()], axis=0)
        vel = np.mean([st.vel_ned_mps for st in states.values()], axis=0)
        placed = [p.placed(centre, self._aim_velocity(p, now_s, vel)) for p in due]
        with self._cond:
            self.placed.update({p.name: p for p in placed})
        return placed

    def _aim_velocity(self, plan: IntruderPlan, now_s: float, measured) -> np.ndarray:
        """The formation's mean velocity until an aimed track is to cross it: the route
        leader's over that time (a swarm still catching up with the leader would be aimed
        at by its velocity of the moment, and missed, or hit from inside), else the
        formation's of the moment."""
        if self.route is None or plan.cross_after_s is None:
            return np.asarray(measured, dtype=float)
        here = leader_at(self.route, now_s)[0]
        there = leader_at(self.route, now_s + plan.cross_after_s)[0]
        vel = np.zeros(3)
        vel[:len(here)] = (there - here) / plan.cross_after_s
        return vel

    def live_intruders(self, now_s: float) -> list[tuple[IntruderPlan, np.ndarray]]:
        if self.route_t0_s is None:
            return []
        out = []
        for plan in list(self.placed.values()):
            t = now_s - self.route_t0_s - plan.start_s
            if 0.0 <= t < plan.duration_s:
                out.append((plan, plan.position_at(t)))
        return out

    def intruders_done(self, now_s: float) -> bool:
        """Every track has been placed and has ended."""
        return len(self.placed) == len(self.intruders) and not self.live_intruders(now_s)

    def snapshot(self) -> dict[int, pl.UavState]:
        with self._cond:
            return dict(self.states)

    def formation_error_m(self, states: dict[int, pl.UavState]) -> float:
        """Formation error of the whole swarm (inf while a UAV does not report)."""
        if len(states) < self.n:
            return math.inf
        return swarm_figures(states, self.offsets).formation_error_m

    def wait(self, timeout_wall_s: float) -> None:
        """Until the next state arrives (or the timeout)."""
        with self._cond:
            self._cond.wait(timeout_wall_s)

    def link_loss(self) -> dict:
        with self._cond:
            links = [link for st in self.stats.values() for link in st.links]
        used = sum(link.used for link in links)
        dropped = sum(link.dropped for link in links)
        stale = sum(link.stale for link in links)
        late = sum(link.late for link in links)
        total = used + dropped + stale + late
        return {"dropped": dropped, "stale": stale, "late": late, "used": used,
                "measured_p": round(dropped / total, 4) if total else None}

    def shield(self) -> dict:
        """The safety shield's work, from the agents' newest stats."""
        with self._cond:
            stats = list(self.stats.values())
        return {"interventions": sum(st.shield_interventions for st in stats),
                "infeasible_steps": sum(st.shield_infeasible_steps for st in stats),
                "uavs_held": sorted(st.id for st in stats if st.shield_interventions)}

    def timing(self) -> dict:
        """Whether the agents flew the synchronous step (groundstation.step_timing), from
        their newest stats, with the loop latency."""
        with self._cond:
            stats = list(self.stats.values())
        latency = [st.loop_latency_p99_ms for st in stats if st.loop_latency_p99_ms is not None]
        return {**step_timing(stats).as_dict(),
                "worst_loop_latency_p99_ms": _round(max(latency), 3) if latency else None}


@dataclass(frozen=True)
class PhaseResult:
    name: str
    ok: bool
    duration_s: float
    waiting_for: tuple[int, ...] = ()  # UAVs that had not got there when time ran out


class ScenarioRun:
    """One flight of a scenario over ``bus``; ``run()`` returns the summary."""

    def __init__(self, scenario: Scenario, bus: SwarmBus, n: int, speedup: float, *,
                 link_loss: float | None = None, progress: TextIO = sys.stderr,
                 on_tick: Callable[[FlightWatch], None] | None = None):
        self.scenario = scenario
        self.bus = bus
        self.n = n
        self.clock = SimClock(speedup)
        self.progress = progress
        self.on_tick = on_tick
        self.settings = scenario.settings(n)
        if link_loss is not None:
            self.settings = [dataclasses.replace(s, loss_p=link_loss)
                             if isinstance(s, pl.LinksSetting) else s for s in self.settings]
            if not any(isinstance(s, pl.LinksSetting) for s in self.settings):
                self.settings.append(pl.LinksSetting(loss_p=link_loss))
        formation = next(s for s in self.settings if isinstance(s, pl.FormationSetting))
        self.watch = FlightWatch(n=n, offsets=np.array(formation.offsets_ned_m),
                                 collision_distance_m=scenario.collision_distance_m,
                                 clock=self.clock, intruders=scenario.intruders,
                                 period_s=next((s.sigma_s for s in self.settings
                                                if isinstance(s, pl.GainsSetting)), DEFAULT_SIGMA_S))
        self.phases: list[PhaseResult] = []
        self._published_intruders: set[str] = set()

    def say(self, text: str) -> None:
        print(f"[{self.clock.now_s():7.1f} s] {text}", file=self.progress, flush=True)

    # --- the phases ---------------------------------------------------------------------

    def _until(self, name: str, limit_s: float,
               done: Callable[[dict], bool] | None = None) -> PhaseResult:
        """Tick until ``done(states)`` holds or ``limit_s`` simulated seconds pass; with no
        ``done``, the phase is a hold that succeeds once its time has passed."""
        start = self.clock.now_s()
        self._lacking: list[int] = []
        self.say(f"phase {name} started (limit {limit_s:.0f} s)")
        while True:
            self._tick()
            now = self.clock.now_s()
            if done is not None and done(self.watch.snapshot()):
                result = PhaseResult(name, True, now - start)
                break
            if now - start >= limit_s:
                result = PhaseResult(name, done is None, now - start, tuple(self._lacking))
                break
            self.watch.wait(TICK_WALL_S)
        self.phases.append(result)
        self.say(f"phase {name} {'done' if result.ok else 'TIMED OUT'} after "
                 f"{result.duration_s:.1f} s"
                 + (f", waiting for UAV(s) {list(result.waiting_for)}" if result.waiting_for else ""))
        return result

    def _every_uav(self, test: Callable[[pl.UavState], bool]) -> Callable[[dict], bool]:
        """A phase predicate: every UAV 1..n reports and passes ``test`` (the ones that do not
        are kept, to be named if the phase times out)."""
        def done(states: dict) -> bool:
            self._lacking = [i for i in range(1, self.n + 1)
                             if i not in states or not test(states[i])]
            return not self._lacking
        return done

    def _tick(self) -> None:
        now = self.clock.now_s()
        for plan in self.watch.place_intruders(now):
            self.say(f"intruder {plan.name} placed at {np.round(plan.pos_ned_m, 1).tolist()}, "
                     f"moving {list(plan.vel_ned_mps)} m/s")
        live = self.watch.live_intruders(now)
        names = set()
        for plan, pos in live:
            vel = plan.vel_ned_mps
            self.bus.publish(pl.IntruderTrack(name=plan.name, pos_ned_m=pos, vel_ned_mps=vel,
                                              radius_m=plan.radius_m, stamp_s=time.time()))
            names.add(plan.name)
        for gone in self._published_intruders - names:
            self.bus.clear_intruder(gone)
            self.say(f"intruder {gone} gone")
        self._published_intruders = names
        if self.on_tick is not None:
            self.on_tick(self.watch)

    def _send(self, setting: pl.Setting) -> pl.Setting:
        setting = dataclasses.replace(setting, revision=pl.new_revision())
        self.bus.publish(setting)
        return setting

    def _formed_since(self) -> Callable[[dict], bool]:
        """A predicate: the shape has held (every UAV in formation mode) for FORMED_HOLD_S."""
        since: list[float | None] = [None]

        def formed(states: dict) -> bool:
            ok = (self.watch.formation_error_m(states) < self.scenario.formed_error_m
                  and all(st.mode == "formation" for st in states.values()))
            now = self.clock.now_s()
            if not ok:
                since[0] = None
                return False
            if since[0] is None:
                since[0] = now
            return now - since[0] >= FORMED_HOLD_S

        return formed

    def run(self) -> dict:
        sc, n, watch = self.scenario, self.n, self.watch
        self.bus.on_states(watch.on_state)
        self.bus.on_stats(watch.on_stats)
        wall0 = time.monotonic()
        result: dict = {"scenario": sc.name, "vehicles": n, "speedup": self.clock.speedup}
        self.bus.watch_presence(watch.on_join, watch.on_leave)
        limit_s = SETTINGS_TIMEOUT_WALL_S * self.clock.speedup
        ok = self._until("presence", limit_s, lambda st: len(watch.present) >= n).ok
        # settings first, then every agent's acknowledgement (UavState.revisions); re-sent
        # now and then for any that missed them
        sent = [self._send(s) for s in self.settings]
        resend = Every(RESEND_WALL_S, lambda: [self.bus.publish(s) for s in sent])
        acknowledged = self._every_uav(lambda st: all(
            st.revisions.get(s.KIND, -1) >= s.revision for s in sent))
        ok = ok and self._until("settings", limit_s,
                                lambda st: resend() or acknowledged(st)).ok
        formation_time = reform_time = None
        if ok:
            # agents climb and hold; "start" then begins formation flight for all at once
            self._send(pl.FlightSetting(action="takeoff", alt_m=sc.takeoff_alt_m))
            watch.airborne = True
            ok = self._until("takeoff", sc.durations.takeoff_s, self._every_uav(lambda s: (
                s.armed and abs(-s.pos_ned_m[2] - sc.takeoff_alt_m) < ALT_TOLERANCE_M))).ok
        if ok:
            t_start = self.clock.now_s()
            self._send(pl.FlightSetting(action="start"))
            form = self._until("form", sc.durations.form_s, self._formed_since())
            ok = form.ok
            if ok:
                formation_time = self.clock.now_s() - FORMED_HOLD_S - t_start
        if ok and sc.durations.hover_s > 0:
            self._until("hover", sc.durations.hover_s)
        if ok:
            route = self._send(sc.route)
            watch.route_t0_s = self.clock.now_s()
            watch.route = Route(np.array(route.waypoints_ned_m, dtype=float), route.speed_mps,
                                start_s=watch.route_t0_s)
            route_len = float(np.sum(np.linalg.norm(np.diff(
                np.array(route.waypoints_ned_m), axis=0), axis=1)))
            fly_s = route_len / route.speed_mps
            intruders_end = max((p.start_s + p.duration_s for p in sc.intruders), default=0.0)
            # the route's time plus the intruders' tracks: the disturbance has passed by then
            self._until("route", min(sc.durations.route_s, max(fly_s, intruders_end)))
            formed = self._formed_since()
            reform = self._until("reform", sc.durations.reform_s, lambda st: (
                watch.intruders_done(self.clock.now_s()) and formed(st)))
            if reform.ok:
                # from the end of the disturbance: the last avoidance, else the last track's end
                ends = [watch.route_t0_s + p.start_s + p.duration_s for p in sc.intruders]
                disturbed_until = (watch.last_avoid_s if watch.last_avoid_s is not None
                                   else max(ends, default=watch.route_t0_s))
                reform_time = max(0.0, self.clock.now_s() - FORMED_HOLD_S - disturbed_until)
            ok = reform.ok
        # land whatever happened before: a swarm is never left in the air
        for name in self._published_intruders:
            self.bus.clear_intruder(name)
        self._published_intruders = set()
        self._send(pl.FlightSetting(action="land"))
        landed = self._until("land", sc.durations.land_s, self._every_uav(lambda s: (
            not s.armed and -s.pos_ned_m[2] < LANDED_ALT_M))).ok
        watch.airborne = False
        avoided = bool(watch.avoided_by) and watch.intruder_collisions == 0
        result.update({
            "formed": formation_time is not None,
            "formation_time_s": _round(formation_time),
            "reformed": reform_time is not None,
            "reform_time_s": _round(reform_time),
            "intruder_avoided": avoided,
            "uavs_that_avoided": sorted(watch.avoided_by),
            "min_separation_m": _round(watch.min_separation_m),
            "min_intruder_distance_m": _round(watch.min_intruder_distance_m),
            "collisions": watch.collisions,
            "intruder_collisions": watch.intruder_collisions,
            "collision_distance_m": sc.collision_distance_m,
            "link_loss": {"configured_p": next(
                (s.loss_p for s in self.settings if isinstance(s, pl.LinksSetting)), 0.0),
                **watch.link_loss()},
            "agent_timing": watch.timing(),
            "shield": {"on": next((s.shield for s in self.settings if isinstance(s, pl.AvoidanceSetting)),
                                  True), **watch.shield()},
            "landed": landed,
            "phases": {p.name: {"ok": p.ok, "duration_s": _round(p.duration_s),
                                **({"waiting_for": list(p.waiting_for)} if p.waiting_for else {})}
                       for p in self.phases},
            "sim_time_s": _round(self.clock.now_s()),
            "flight_wall_time_s": _round(time.monotonic() - wall0),
        })
        result["ok"] = summary_ok(result, bool(sc.intruders))
        return result


def summary_ok(summary: dict, intruders: bool) -> bool:
    """What a scenario claims: formed, re-formed, landed, no collision, every intruder avoided
    (if it had any), and all of it flown as the synchronous step."""
    return bool(summary["formed"] and summary["reformed"] and summary["landed"]
                and summary["collisions"] == 0 and (summary["intruder_avoided"] or not intruders)
                and summary["agent_timing"]["synchronous"])


def _round(value: float | None, digits: int = 2) -> float | None:
    if value is None or not math.isfinite(value):
        return None
    return round(float(value), digits)
