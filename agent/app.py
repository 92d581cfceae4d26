"""One UAV's agent: its vehicle over MAVLink, its identity on the swarm bus, its control loop.

An :class:`Agent` runs inside an :class:`agent.host.AgentHost`, which holds the one Zenoh
session and the one asyncio loop of its process, for one agent or many co-hosted ones
(``swarm-agent --ids``); ``Agent(options).run()`` is a host of one. Until :meth:`Agent.stop`
(which `swarm-agent` calls on SIGINT/SIGTERM, agent.stop_signals) an agent:

- serves the settings it runs to late joiners and its missions (:meth:`attach`), holds its
  presence token and takes the swarm's current settings on joining (:meth:`take_settings`);
  the host feeds it every state, setting and intruder sample the bus delivers (decoded once
  for all the agents of the process);
- connects its vehicle (``target_sysid`` = its UAV id), retrying for ever while the vehicle is
  unreachable; meanwhile it publishes its stats with ``vehicle_link_up = false``;
- every control period ``sigma / speedup`` wall seconds, on absolute deadlines: reads the
  vehicle state, converts it into the swarm frame, publishes its ``UavState``, and while it
  flies formation runs :class:`agent.loop.ControlStep` and sends the velocity setpoint.
  Before the swarm has an origin the state goes out all the same, without the swarm-frame
  position (global position, home, modes, GPS/EKF and the settings' revisions: what the
  ground station needs to see the UAV, pick an origin and see its commands applied);
- carries out flight commands (the ``flight`` setting) aimed at it;
- carries missions to its vehicle for the ground station (:mod:`agent.mission_service`);
- publishes ``UavStats`` once a second.

Leaving (a signal or stop()): the vehicle is told to hold (if it was flying formation), the
vehicle link is closed, and the host closes the session. One of its tasks raising ends the
agent the same way (:class:`AgentFailed`), and the host withdraws its presence and
queryables while its co-hosted agents fly on. A SIGKILLed agent cannot do that: its vehicle's
setpoints stop and the autopilot holds by itself (ArduCopter GUIDED's timeout, PX4 leaving
OFFBOARD).
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from dataclasses import dataclass

import numpy as np

from agent.bus.payloads import (
    ALT_AMSL_RANGE_M,
    FlightSetting,
    GeoPoint,
    IntruderTrack,
    LinkStat,
    PayloadError,
    Setting,
    UavState,
    UavStats,
)
from agent.bus.session import SwarmBus
from agent.bus.settings import SettingsStore
from agent import log_tags
from agent.errors import AgentError
from agent.interest import Hosted, reach_m
from agent.loop import (
    FLYING_MODES,
    INTRUDER_EXPIRE_S,
    ControlStep,
    Obstacle,
    adsb_obstacle,
)
from agent.maths.geodesy import global_to_ned
from agent.mission_service import MissionService
from agent.neighbours import STALE_AFTER_PERIODS, NeighbourTable
from agent.settings import SettingsApplier
from agent.slots import SlotCounter, SlotGrid
from agent.stats import Rolling
from agent.tracks import RecentTracks

log = logging.getLogger(__name__)

STATS_PERIOD_S = 1.0  # wall seconds between UavStats
STATS_PHASE_STEP = 0.618034  # UAV i's stats at phase (i x this) mod 1 of the period: spread for any count
RECONNECT_WAIT_S = 1.0  # wall seconds between vehicle connection attempts
CONNECT_TIMEOUT_S = 5.0
HOLD_ON_EXIT_TIMEOUT_S = 3.0
BRAKE_S = 0.2  # vehicle seconds of zero-velocity setpoints before a hold
FLIGHT_COMMAND_TIMEOUT_S = 60.0  # wall seconds; a takeoff at real time fits easily
POSITION_STALE_MIN_S = 1.0  # vehicle seconds: never call a position stale sooner
#: Intruder tracks an agent keeps at once (whoever may publish them could send many names).
MAX_INTRUDER_TRACKS = 256
#: Setpoints re-sent this often (vehicle time) between control steps: the 10 Hz both
#: autopilots are happy with, and no more (an agent's CPU goes mostly into MAVLink).
SETPOINT_RATE_HZ = 10.0
NO_STEP = ((), None, False)  # what a UAV that flies no formation step says of its last one


class AgentFailed(AgentError):
    """One of an agent's tasks raised: the agent left the swarm, its vehicle held."""


@dataclass(frozen=True)
class AgentOptions:
    uav_id: int
    vehicle_url: str
    zenoh: str
    swarm: str
    speedup: float = 1.0
    signing_key: bytes | None = None
    stale_after_periods: float = STALE_AFTER_PERIODS
    seed: int = 0
    all_states: bool = False  # every UAV's states, not only those its host's agents need


class Agent:
    def __init__(self, options: AgentOptions) -> None:
        self.options = options
        self.uav_id = options.uav_id
        self.settings = SettingsApplier(options.uav_id)
        self.store = SettingsStore()
        self.table: NeighbourTable[UavState] = NeighbourTable(options.uav_id)
        self.control = ControlStep(options.uav_id, options.speedup, seed=options.seed,
                                   stale_after_periods=options.stale_after_periods)
        self.latency_s = Rolling()
        self.mode = "idle"
        self.vehicle = None
        self.bus: SwarmBus | None = None
        self.missions: MissionService | None = None
        self._settings_queryable = None
        self._intruders: RecentTracks[str, Obstacle] = RecentTracks(MAX_INTRUDER_TRACKS)
        self._seq = 0
        self._hold_alt_m: float | None = None
        self._flight_done = 0  # revision of the last flight command carried out (or skipped)
        self._flight_wake = asyncio.Event()
        self._stop = asyncio.Event()
        self.ready = asyncio.Event()  # set once on the bus with the swarm's current settings
        self.slots = SlotCounter()
        self.compute_lateness_s = Rolling()  # how long after t_k + delta each step began
        self.arrival_s = Rolling()  # neighbours' states: receive time - their t_k
        self._last_step = NO_STEP  # (neighbours, setpoint, shielded) of the last step
        self.pos_ned_m: tuple[float, ...] | None = None  # the newest swarm-frame position published
        self.states_heard = 0  # states its host handed this agent (its own interest)
        self.on_moved = None  # the host's hook, called when this UAV's region cell changed

    # ------------------------------------------------------------------ bus intake --
    # Called by the AgentHost's one subscription of each kind: a sample is decoded once; a
    # setting or track goes to every agent it hosts (each takes what concerns it), a state to
    # those whose own interest wants it (agent.interest).

    def on_state(self, state: UavState, recv_s: float) -> None:
        self.states_heard += 1
        if state.pos_ned_m is not None:  # no swarm-frame position yet: no formation neighbour
            if self.table.offer(state.id, state) and state.slot is not None:
                self.arrival_s.add(recv_s - state.stamp_s)

    def on_setting(self, setting: Setting, _recv_s: float | None = None) -> None:
        if not self.settings.offer(setting):
            return
        for kind, running in self.settings.running.items():
            self.store.offer(running)
        if isinstance(setting, FlightSetting) or self.settings.config.flight is not None:
            self._flight_wake.set()

    def on_intruder(self, track: IntruderTrack, _recv_s: float) -> None:
        self._intruders.put(track.name, Obstacle(np.array(track.pos_ned_m), np.array(track.vel_ned_mps),
                                                 track.radius_m, track.stamp_s))

    def on_intruder_clear(self, name: str, _recv_s: float) -> None:
        self._intruders.pop(name)

    # ------------------------------------------------------------------ main --

    def stop(self) -> None:
        self._stop.set()

    async def run(self) -> int:
        """This agent alone on a bus session of its own: a host of one (agent.host)."""
        from agent.host import AgentHost

        return await AgentHost([self]).run()

    def attach(self, bus: SwarmBus, loop: asyncio.AbstractEventLoop) -> None:
        """Serve this UAV's queryables on ``bus``: its settings (to late joiners) and its
        missions. Before its presence token: whoever sees the UAV finds them."""
        self.bus = bus
        self._settings_queryable = bus.serve_settings(self.store)
        self.missions = MissionService(self.uav_id, bus, lambda: self.vehicle, loop)
        self.missions.start()

    def take_settings(self, current: dict[str, Setting]) -> None:
        """The swarm's settings fetched on joining; the agent is then ready."""
        for setting in sorted(current.values(), key=lambda s: s.revision):
            self.on_setting(setting)
        log.info("agent %d joined swarm %r with settings %s", self.uav_id, self.bus.swarm,
                 sorted(self.settings.running))
        self.ready.set()

    def withdraw(self) -> None:
        """Leave the swarm while the bus stays open (for the agents co-hosted with this one):
        presence token and queryables withdrawn, as a process of its own that ended."""
        self.bus.withdraw_presence(self.uav_id)
        self.bus.undeclare(self._settings_queryable)
        self.missions.stop()

    async def fly(self) -> None:
        """Run this UAV (vehicle link, control loop, stats, flight commands) until stop().

        A task that raises fails the agent (AgentFailed, after the vehicle was put on hold):
        a bug must not leave a UAV flying on its last setpoint while its agent looks alive.
        Every log line of its tasks is tagged with its UAV id (agent.log_tags)."""
        log_tags.current_uav.set(str(self.uav_id))
        tasks = [asyncio.create_task(self._vehicle_keeper(), name=f"vehicle {self.uav_id}"),
                 asyncio.create_task(self._control_loop(), name=f"control {self.uav_id}"),
                 asyncio.create_task(self._stats_loop(), name=f"stats {self.uav_id}"),
                 asyncio.create_task(self._flight_worker(), name=f"flight {self.uav_id}")]
        stopped = asyncio.create_task(self._stop.wait())
        failed: asyncio.Task | None = None
        try:
            pending = {*tasks, stopped}
            while failed is None and not stopped.done():
                done, pending = await asyncio.wait(pending, return_when=asyncio.FIRST_COMPLETED)
                failed = next((t for t in done if t is not stopped and not t.cancelled()
                               and t.exception() is not None), None)
        finally:
            for task in (*tasks, stopped):
                task.cancel()
            # the failed task's exception is read below, not raised here
            await asyncio.gather(*tasks, stopped, return_exceptions=True)
        if failed is None:
            log.info("agent %d stopping", self.uav_id)
            await self._leave_vehicle()
            return
        exc, task = failed.exception(), failed.get_name().split()[0]
        log.error("agent %d failed (its %s task raised %r); leaving its vehicle on hold",
                  self.uav_id, task, exc, exc_info=exc)
        await self._leave_vehicle()
        raise AgentFailed(f"agent {self.uav_id}: its {task} task raised {exc!r}") from exc

    async def _leave_vehicle(self) -> None:
        vehicle = self.vehicle
        if vehicle is None:
            return
        try:
            if vehicle.velocity_control:
                await asyncio.wait_for(vehicle.hold(), HOLD_ON_EXIT_TIMEOUT_S)
        except (AgentError, asyncio.TimeoutError) as exc:
            log.warning("could not put vehicle %d on hold while leaving: %s", self.uav_id, exc)
        await vehicle.close()

    # ------------------------------------------------------------------ vehicle --

    async def _vehicle_keeper(self) -> None:
        """Connect the vehicle, retrying for ever; the Vehicle itself recovers a lost link."""
        from agent.vehicle.vehicle import Vehicle

        while self.vehicle is None:
            try:
                self.vehicle = await Vehicle.connect(
                    self.options.vehicle_url, target_sysid=self.uav_id,
                    signing_key=self.options.signing_key, speedup=self.options.speedup,
                    timeout_s=CONNECT_TIMEOUT_S, setpoint_rate_hz=SETPOINT_RATE_HZ)
            except AgentError as exc:
                log.warning("vehicle %d not reachable at %s: %s; retrying", self.uav_id,
                            self.options.vehicle_url, exc)
                await asyncio.sleep(RECONNECT_WAIT_S)
                continue
            log.info("vehicle %d connected (%s) on %s", self.uav_id, self.vehicle.autopilot.name,
                     self.options.vehicle_url)
            self._flight_wake.set()

    def _vehicle_ok(self):
        """The vehicle's state if the link is up and its position fresh, else None.

        Fresh: newer than the neighbours' staleness bound. A vehicle whose telemetry stalls is
        flown blind by its last setpoint, so the loop treats it as unhealthy (and brakes).
        """
        if self.vehicle is None:
            return None
        state = self.vehicle.state
        if not state.link_alive or not state.has_position:
            return None
        bound_s = max(self.options.stale_after_periods * self.control.period_s(self.settings.config),
                      POSITION_STALE_MIN_S / self.options.speedup)  # slow position streams
        if time.time() - state.position_stamp_s > bound_s:
            return None
        return state

    # ------------------------------------------------------------------ flight commands --

    async def _flight_worker(self) -> None:
        while True:
            await self._flight_wake.wait()
            self._flight_wake.clear()
            cmd = self.settings.config.flight
            if cmd is None or cmd.revision <= self._flight_done or self.vehicle is None:
                continue
            self._flight_done = cmd.revision
            if not cmd.applies_to(self.uav_id):
                continue
            try:
                await asyncio.wait_for(self._fly(cmd), FLIGHT_COMMAND_TIMEOUT_S)
            except (AgentError, ValueError, asyncio.TimeoutError) as exc:
                log.warning("flight command %r failed on UAV %d: %s", cmd.action, self.uav_id,
                            str(exc) or "no answer in time")
                if cmd.action == "hold":
                    await self._hold_by_setpoints()

    async def _fly(self, cmd: FlightSetting) -> None:
        vehicle = self.vehicle
        log.info("UAV %d: flight command %s%s", self.uav_id, cmd.action,
                 f" to {cmd.alt_m:g} m" if cmd.alt_m else "")
        if cmd.action == "arm":
            await vehicle.arm()
        elif cmd.action == "takeoff":
            # Climb, then hold there: formation flight begins with "start", all UAVs at once.
            # From the air (a takeoff while landing, or an agent restarted mid-flight) the
            # vehicle climbs or descends to the altitude and holds there.
            if self.mode in FLYING_MODES and vehicle.velocity_control:
                return  # already flying formation: a repeated takeoff changes nothing
            self.mode = "takeoff"
            try:
                await vehicle.takeoff(cmd.alt_m)
            except BaseException:
                self.mode = "hold" if vehicle.state.in_air else "idle"  # not left at "takeoff"
                raise
            self.mode = "hold"
        elif cmd.action == "start":
            await self._start_formation()
        elif cmd.action == "pause":
            pass  # the route leader stops (agent.loop.ControlStep.leader); formation goes on
        elif cmd.action == "hold":
            self.mode = "hold"
            if vehicle.velocity_control:  # brake at once; the mode change may take a while
                vehicle.set_velocity_ned((0.0, 0.0, 0.0), alt_m=vehicle.state.alt_m)
                await asyncio.sleep(BRAKE_S / self.options.speedup)  # let the streamer send it
            await vehicle.hold()
        elif cmd.action == "land":
            self.mode = "land"
            await vehicle.land()
        elif cmd.action == "rtl":
            self.mode = "rtl"
            await vehicle.rtl()

    async def _hold_by_setpoints(self) -> None:
        """The autopilot did not take its hold mode: hold with zero-velocity setpoints."""
        vehicle = self.vehicle
        try:
            await asyncio.wait_for(vehicle.start_velocity_control(), FLIGHT_COMMAND_TIMEOUT_S)
            vehicle.set_velocity_ned((0.0, 0.0, 0.0), alt_m=vehicle.state.alt_m)
            log.warning("UAV %d holds with zero-velocity setpoints instead", self.uav_id)
        except (AgentError, asyncio.TimeoutError) as exc:
            log.error("UAV %d cannot be made to hold: %s", self.uav_id, str(exc) or "no answer in time")

    @staticmethod
    def _airborne(state, min_alt_m: float = 1.0) -> bool:
        return state.armed and state.relative_alt_m > min_alt_m  # NaN (no position) -> False

    async def _start_formation(self) -> None:
        vehicle = self.vehicle
        state = vehicle.state
        if not self._airborne(state):
            raise AgentError(f"UAV {self.uav_id} is not flying: take off first")
        self._hold_alt_m = state.alt_m
        self.control.reset()
        await vehicle.start_velocity_control()
        self.mode = "formation"

    # ------------------------------------------------------------------ control loop --

    async def _control_loop(self) -> None:
        """The synchronous step (agent.slots): at t_k publish x_i(k), at t_k + delta compute
        u_i(k) from the neighbours' states of slot k and send the setpoint."""
        grid = None
        while True:
            cfg = self.settings.config
            if self.control.grid(cfg) != grid:  # a gains setting: new period or epoch
                grid = self.control.grid(cfg)
                self.slots.regrid()
            k = grid.next_slot(time.time())
            await _sleep_until(grid.start_s(k))
            # the settings that came in while it slept: a state must be in the frame of the
            # origin revision it carries (an origin moved on the ground was published as the
            # new revision with the old frame's position)
            cfg = self.settings.config
            if self.control.grid(cfg) != grid:
                continue
            self.slots.take(k)
            own = None
            try:
                own = self._publish_slot(cfg, grid, k)
            except Exception:  # one bad step must not stop the loop that keeps the UAV flying
                log.exception("publishing slot %d failed on UAV %d", k, self.uav_id)
            published = cfg
            await _sleep_until(grid.compute_s(k))
            cfg = self.settings.config
            if own is None or self.control.grid(cfg) != grid or cfg.origin != published.origin:
                continue  # nothing to fly on, or the slots or the frame moved under this step
            try:
                self._compute_slot(cfg, grid, k, *own)
            except Exception:
                log.exception("control step %d failed on UAV %d", k, self.uav_id)

    def _publish_slot(self, cfg, grid: SlotGrid, k: int):
        """Phase one of slot k: publish this UAV's state moved on to t_k; return (x_i(k),
        v_i(k)) when there is a swarm-frame position to fly on, else None."""
        t_k = grid.start_s(k)
        state = self._vehicle_ok()
        if state is None:
            self.control.counters.vehicle_unhealthy_steps += 1
            if self.mode in FLYING_MODES and self.vehicle is not None and self.vehicle.velocity_control:
                # blind: stop rather than fly on the last command (resumes with fresh state)
                alt = self._hold_alt_m
                if cfg.origin is not None and cfg.formation_alt_m is not None:
                    alt = cfg.origin[2] + cfg.formation_alt_m
                self.vehicle.set_velocity_ned((0.0, 0.0, 0.0), alt_m=alt)
                self.control.reset()
            if self.vehicle is not None:  # say what is known (a vehicle waiting for its GPS fix)
                self._publish_state(self.vehicle.state, cfg, t_k, k, healthy=False)
            return None
        if cfg.origin is None:  # no swarm frame yet: the state goes without pos_ned_m
            self._publish_state(state, cfg, t_k, k, healthy=True)
            return None
        vel = np.asarray(state.vel_ned_mps, dtype=float)
        # The newest position is from some milliseconds (under load, tenths of a second)
        # before t_k: moved on to t_k along the measured velocity, in vehicle seconds.
        pos = (global_to_ned(state.lat_deg, state.lon_deg, state.alt_m, cfg.origin)
               + vel * (t_k - state.position_stamp_s) * self.options.speedup)
        self._publish_state(state, cfg, t_k, k, healthy=True, pos=pos)
        return pos, vel

    def _compute_slot(self, cfg, grid: SlotGrid, k: int, pos, vel) -> None:
        """Phase two of slot k, at t_k + delta: u_i(k) and the setpoint."""
        t0 = time.perf_counter()
        now_s = time.time()
        self.compute_lateness_s.add(max(0.0, now_s - grid.compute_s(k)))
        vehicle = self.vehicle
        if self.mode in FLYING_MODES and not vehicle.velocity_control:
            self.mode = "hold"  # the vehicle left velocity control (a mode change from outside)
        if not (self.mode in FLYING_MODES and cfg.can_fly_formation):
            self._last_step = NO_STEP
            return
        out = self.control.step(cfg, k, now_s, pos, vel, self.table, self._obstacles(cfg, pos),
                                hold_alt_m=self._hold_alt_m)
        vehicle.set_velocity_ned(out.vel_ned_mps, alt_m=out.alt_m)
        self.control.counters.setpoints_sent += 1
        self.latency_s.add(time.perf_counter() - t0)
        self.mode = "avoid" if out.avoid else "formation"
        self._last_step = (out.neighbours, tuple(float(c) for c in out.vel_ned_mps), out.shielded)

    def _obstacles(self, cfg, pos) -> list[Obstacle]:
        out = list(self._intruders.since(time.time() - INTRUDER_EXPIRE_S / self.options.speedup).values())
        for track in self.vehicle.adsb_tracks.values():
            out.append(adsb_obstacle(track, cfg.origin, float(pos[2])))
        return out

    def _publish_state(self, state, cfg, stamp_s, slot, *, healthy, pos=None) -> None:
        """Publish what is known: the global position, home, fix and modes always; the
        swarm-frame position once there is an origin and a position. The neighbours and the
        setpoint are those of the last step."""
        here = _geo_point(state.lat_deg, state.lon_deg, state.alt_m)
        if pos is None and cfg.origin is not None and here is not None:
            pos = global_to_ned(state.lat_deg, state.lon_deg, state.alt_m, cfg.origin)
        home = state.home and _geo_point(state.home.lat_deg, state.home.lon_deg, state.home.alt_m)
        rel_alt = state.relative_alt_m
        vel = state.vel_ned_mps if all(math.isfinite(v) for v in state.vel_ned_mps) else (0.0, 0.0, 0.0)
        neighbours, cmd_vel, shielded = self._last_step
        msg = UavState(id=self.uav_id, seq=self._seq, stamp_s=stamp_s, slot=slot, pos_ned_m=pos, vel_ned_mps=vel,
                       global_position=here, home=home,
                       # unknown (NaN fails the comparison) or absurd: None
                       relative_alt_m=rel_alt if abs(rel_alt) <= ALT_AMSL_RANGE_M[1] else None,
                       gps_fix_type=state.gps_fix_type, ekf_ready=state.ekf_ready,
                       mode=self.mode, armed=state.armed, flight_mode=state.mode[:32],
                       autopilot=_autopilot_name(state.autopilot), healthy=healthy,
                       neighbours=neighbours, revisions=self.settings.revisions(),
                       cmd_vel_ned_mps=cmd_vel, shielded=shielded)
        self._seq += 1
        self.bus.publish(msg)
        if pos is not None:
            self.pos_ned_m = msg.pos_ned_m
            if self.bus.place(self.uav_id, pos) and self.on_moved is not None:
                self.on_moved()

    def interest(self) -> Hosted:
        """What this agent needs of the others' states (agent.interest), by its settings."""
        cfg = self.settings.config
        neighbours = frozenset()
        if cfg.w is not None and cfg.row < len(cfg.w):
            neighbours = frozenset(int(j) + 1 for j in np.flatnonzero(cfg.w[cfg.row]) if j != cfg.row)
        return Hosted(self.uav_id, self.pos_ned_m, neighbours,
                      reach_m(cfg.avoidance.sense_radius_m, cfg.limits.max_speed_mps, self.options.speedup))

    # ------------------------------------------------------------------ stats --

    def stats(self) -> UavStats:
        c = self.control.counters
        cfg = self.settings.config
        link_up = self._vehicle_ok() is not None
        arrival_p50_s, arrival_p99_s = self.arrival_s.median_p99()
        latency_p50_s, latency_p99_s = self.latency_s.median_p99()
        age_p50_s, age_p99_s = self.control.neighbour_age_s.median_p99()
        return UavStats(
            id=self.uav_id, stamp_s=time.time(), period_s=self.control.period_s(cfg),
            steps=self.slots.steps, missed_deadlines=self.slots.missed,
            step_delay_s=self.control.grid(cfg).delta_s,
            arrival_p50_ms=arrival_p50_s * 1e3, arrival_p99_ms=arrival_p99_s * 1e3,
            arrival_min_ms=self.arrival_s.min() * 1e3,
            compute_lateness_p99_ms=self.compute_lateness_s.p99() * 1e3,
            other_slot_states=c.other_slot_states, shield_interventions=c.shield_interventions,
            shield_infeasible_steps=c.shield_infeasible_steps, states_heard=self.states_heard,
            loop_latency_p50_ms=latency_p50_s * 1e3,
            loop_latency_p99_ms=latency_p99_s * 1e3,
            neighbour_age_p50_s=age_p50_s,
            neighbour_age_p99_s=age_p99_s,
            bad_payloads=self.bus.counters.bad_payloads,
            bus_shed=self.bus.counters.superseded + self.bus.counters.overflowed,
            applied_settings=self.settings.applied, rejected_settings=self.settings.rejected,
            last_rejection=self.settings.last_rejection[:256],
            setpoints_sent=c.setpoints_sent, vehicle_link_up=link_up,
            vehicle_unhealthy_steps=c.vehicle_unhealthy_steps,
            links=tuple(LinkStat(peer_id=j, used=l.used, late=l.late, stale=l.stale, dropped=l.dropped,
                                 out_of_range=l.out_of_range) for j, l in sorted(c.links.items())),
        )

    async def _stats_loop(self) -> None:
        # Each UAV at its own phase of the period: co-hosted agents started together built
        # their stats in one burst each second (about a millisecond each), which pushed the
        # control steps after it late.
        await asyncio.sleep(STATS_PERIOD_S * ((self.uav_id * STATS_PHASE_STEP) % 1.0))
        while True:
            try:
                self.bus.publish(self.stats())
            except Exception:
                log.exception("publishing stats failed on UAV %d", self.uav_id)
            await asyncio.sleep(STATS_PERIOD_S)


async def _sleep_until(wall_s: float) -> None:
    """Sleep until ``time.time()`` reads ``wall_s``: the slots are on the shared wall clock."""
    delay = wall_s - time.time()
    if delay > 0:
        await asyncio.sleep(delay)


def _geo_point(lat_deg: float, lon_deg: float, alt_m: float) -> GeoPoint | None:
    """The position as the bus carries it; None when unknown (NaN) or out of any range."""
    try:
        return GeoPoint(lat_deg=lat_deg, lon_deg=lon_deg, alt_amsl_m=alt_m)
    except PayloadError:
        return None


def _autopilot_name(name: str) -> str:
    name = (name or "").lower()
    return name if name in ("simvehicle", "ardupilot", "px4") else "unknown"
