"""One vehicle over MAVLink, as the agent's control loop sees it.

``vehicle = await Vehicle.connect(url)`` waits for the autopilot's HEARTBEAT, picks its
conventions (:mod:`agent.vehicle.autopilots`), asks for the streams the agent needs and
from then on keeps :attr:`Vehicle.state` current. Flight commands (arm, takeoff, hold,
land, RTL, modes) are acknowledged commands, confirmed by the HEARTBEAT that follows.
Velocity control streams the latest setpoint in the background so that no autopilot
times out between control steps.

Time: ``speedup`` is the vehicle's clock rate (a ``--speedup F`` simvehicle runs F vehicle
seconds per wall second). Durations of vehicle behaviour (heartbeat period, setpoint
rate, climb timeouts, PX4's one second of setpoints before OFFBOARD) are given in vehicle
seconds and scaled; network waits (command acks, parameter echoes) are wall seconds.

Lost link: when heartbeats stop for ``LINK_TIMEOUT_S`` the state says ``link_alive=False``.
The vehicle keeps sending its own heartbeat (which is what makes a udpout vehicle answer
again) and TCP/serial transports reconnect; when heartbeats come back (or the vehicle's
boot time jumps back after a reboot) streams are requested again and the last mode the
agent asked for is restored. A mode change the agent did not command while the link was up
(a pilot's switch, a ground station, a failsafe) wins: velocity control ends and nothing is
restored over it.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import logging
import math
import time
from typing import Callable

from agent.tracks import RecentTracks
from agent.vehicle.adsb import AdsbTrack, track_from_adsb_vehicle
from agent.vehicle.autopilots import DATA_STREAMS, Autopilot, autopilot_for
from agent.vehicle.commands import MAV_RESULT_UNSUPPORTED, CommandSender
from agent.vehicle.errors import (
    CommandError,
    CommandRejected,
    CommandTimeout,
    ConnectTimeout,
    UnsupportedAutopilot,
    VehicleError,
    VehicleTimeout,
)
from agent.vehicle.link import DEFAULT_SOURCE_SYSTEM, MavlinkLink
from agent.vehicle.params import ParamClient
from agent.vehicle.setpoints import SetpointStreamer, VelocitySetpoint, altitude_hold_vz, make_setpoint
from agent.vehicle.state import (
    Home,
    LandedState,
    VehicleState,
    estimator_position_ok,
    home_from_home_position,
    position_from_global_position_int,
    takeoff_tolerance_m,
)

log = logging.getLogger(__name__)

MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_INVALID = 8
MAV_STATE_ACTIVE = 4
MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_FRAME_LOCAL_NED = 1
MAV_SYS_STATUS_PREARM_CHECK = 0x10000000
FORCE_DISARM_MAGIC = 21196

CMD_NAV_TAKEOFF = 22
CMD_DO_SET_MODE = 176
CMD_ARM_DISARM = 400
CMD_SET_MESSAGE_INTERVAL = 511
CMD_REQUEST_MESSAGE = 512
CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
MSG_AUTOPILOT_VERSION = 148
MSG_HOME_POSITION = 242
CAP_PARAM_ENCODE_BYTEWISE = 16
CAP_PARAM_ENCODE_C_CAST = 131072

# vehicle seconds
HEARTBEAT_PERIOD_S = 1.0
LINK_TIMEOUT_S = 3.0
POSITION_STALE_S = 3.0  # heartbeats but no position this long: ask for the streams again
ADSB_EXPIRE_S = 10.0
MAX_ADSB_TRACKS = 256  # aircraft kept at once: far more than a receiver reports near a UAV
MODE_CONFIRM_S = 3.0
ARM_RETRY_PERIOD_S = 1.0
READY_TIMEOUT_S = 15.0  # a fresh vehicle refuses arming and position modes for a few seconds
DEFAULT_SETPOINT_RATE_HZ = 20.0
# wall-second floors so that high speedups do not turn scheduling jitter into failures
MIN_LINK_TIMEOUT_WALL_S = 2.0
MIN_CONFIRM_WALL_S = 3.0
MIN_TICK_WALL_S = 0.02
MAX_SETPOINT_RATE_WALL_HZ = 200.0


class Vehicle:
    """A connected vehicle. Create with :meth:`connect`; close with :meth:`close`."""

    def __init__(self, link: MavlinkLink, *, target_sysid: int | None = None, speedup: float = 1.0,
                 setpoint_rate_hz: float = DEFAULT_SETPOINT_RATE_HZ) -> None:
        if not (math.isfinite(speedup) and speedup > 0):
            raise ValueError(f"speedup must be a positive number, got {speedup!r}")
        if not (math.isfinite(setpoint_rate_hz) and setpoint_rate_hz >= 10.0):
            raise ValueError("setpoint_rate_hz must be at least 10 (vehicle time)")
        if target_sysid is not None and not 1 <= target_sysid <= 255:
            raise ValueError(f"target_sysid must be 1..255, got {target_sysid}")
        self.link = link
        self.speedup = float(speedup)
        self._target_sysid = target_sysid
        self.sysid: int | None = None
        self.compid: int | None = None
        self.autopilot: Autopilot | None = None
        self._locked: asyncio.Future = asyncio.get_running_loop().create_future()

        # latest telemetry (mutable; snapshots go out as VehicleState)
        self._position = None
        self._position_stamp_s = math.nan
        self._position_wall = -math.inf  # last GLOBAL_POSITION_INT, with or without a fix
        self._armed = False
        self._custom_mode: int | None = None
        self._system_status = 0
        self._landed_state = LandedState.UNDEFINED
        self._home: Home | None = None
        self._gps_fix_type: int | None = None
        self._ekf_ready: bool | None = None
        self._ready_to_arm: bool | None = None
        self._heartbeat_wall = -math.inf
        self._link_alive = False
        self._local_origin_alt_m: float | None = None  # AMSL altitude of LOCAL_POSITION_NED's z = 0
        self._statustext: collections.deque = collections.deque(maxlen=16)
        self._param_bytewise: bool | None = None  # from AUTOPILOT_VERSION; None until known
        self._version_seen = asyncio.Event()
        self._adsb: RecentTracks[int, AdsbTrack] = RecentTracks(MAX_ADSB_TRACKS)
        self._adsb_callbacks: list[Callable[[AdsbTrack], None]] = []

        # what the agent asked for, restored after a lost link
        self._wanted_mode: str | None = None
        self._velocity_control = False
        self._setpoint = VelocitySetpoint((0.0, 0.0, 0.0))
        self._boot_ms = 0
        self._mode_lock = asyncio.Lock()

        self._waiters: set[asyncio.Future] = set()
        self._tasks: set[asyncio.Task] = set()
        self._recovery: asyncio.Task | None = None
        self._streams: asyncio.Task | None = None
        self._last_stream_request_wall = -math.inf
        self._loop = asyncio.get_running_loop()
        self._t0 = self._loop.time()

        self.commands = CommandSender(link, self._target, self._latest_statustext)
        self.params = ParamClient(link, self._target, self._param_candidates, self._bytewise)
        rate_wall_hz = min(MAX_SETPOINT_RATE_WALL_HZ, setpoint_rate_hz * self.speedup)
        self._streamer = SetpointStreamer(self._send_setpoint, 1.0 / rate_wall_hz)

        link.peer_filter = self._from_vehicle_system
        for msg_type, handler in (
            ("HEARTBEAT", self._on_heartbeat),
            ("GLOBAL_POSITION_INT", self._on_global_position),
            ("LOCAL_POSITION_NED", self._on_local_position),
            ("EXTENDED_SYS_STATE", self._on_extended_sys_state),
            ("SYS_STATUS", self._on_sys_status),
            ("HOME_POSITION", self._on_home_position),
            ("GPS_RAW_INT", self._on_gps_raw),
            ("EKF_STATUS_REPORT", self._on_estimator_status),
            ("ESTIMATOR_STATUS", self._on_estimator_status),
            ("STATUSTEXT", self._on_statustext),
            ("AUTOPILOT_VERSION", self._on_autopilot_version),
            ("ADSB_VEHICLE", self._on_adsb_vehicle),
        ):
            link.add_handler(msg_type, handler)

    # ------------------------------------------------------------------ connecting --

    @classmethod
    async def connect(cls, url: str, *, target_sysid: int | None = None, signing_key: bytes | None = None,
                      speedup: float = 1.0, timeout_s: float = 10.0,
                      source_system: int = DEFAULT_SOURCE_SYSTEM,
                      setpoint_rate_hz: float = DEFAULT_SETPOINT_RATE_HZ) -> "Vehicle":
        """Open ``url``, wait (``timeout_s`` wall seconds) for an autopilot's HEARTBEAT
        (from ``target_sysid`` if given, else the first one), detect its firmware and
        request its streams. Raises ConnectTimeout, UnsupportedAutopilot, LinkUrlError."""
        link = MavlinkLink(url, source_system=source_system, signing_key=signing_key)
        vehicle = cls(link, target_sysid=target_sysid, speedup=speedup, setpoint_rate_hz=setpoint_rate_hz)
        await link.open()
        vehicle._spawn(vehicle._monitor())
        try:
            await asyncio.wait_for(asyncio.shield(vehicle._locked), timeout_s)
        except asyncio.TimeoutError:
            stats = link.stats()
            await vehicle.close()
            hint = ""
            if stats.refused_signature:
                hint = f"; {stats.refused_signature} frames refused for their signature (wrong or missing key?)"
            elif stats.frames_in:
                hint = f"; {stats.frames_in} frames arrived, none a HEARTBEAT from a matching autopilot"
            elif stats.bad_frames:
                hint = f"; {stats.bad_frames} malformed frames"
            wanted = f"sysid {target_sysid}" if target_sysid else "any autopilot"
            raise ConnectTimeout(f"no HEARTBEAT from {wanted} on {link.url} within {timeout_s:g} s{hint}") from None
        except BaseException:  # UnsupportedAutopilot, cancellation
            await vehicle.close()
            raise
        try:
            await vehicle._request_streams()
        except BaseException:
            await vehicle.close()
            raise
        vehicle._spawn(vehicle._request_once())
        return vehicle

    async def close(self) -> None:
        """Stop streaming, stop background tasks and close the link."""
        await self._streamer.stop()
        for task in list(self._tasks):
            task.cancel()
        for task in list(self._tasks):
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task
        await self.link.close()

    async def __aenter__(self) -> "Vehicle":
        return self

    async def __aexit__(self, *exc) -> None:
        await self.close()

    def _spawn(self, coro) -> asyncio.Task:
        task = asyncio.create_task(coro)
        self._tasks.add(task)
        task.add_done_callback(self._task_done)
        return task

    def _task_done(self, task: asyncio.Task) -> None:
        self._tasks.discard(task)
        if not task.cancelled() and task.exception() is not None:
            log.warning("vehicle task failed: %r", task.exception())

    # ------------------------------------------------------------------ state --

    @property
    def state(self) -> VehicleState:
        """A snapshot of the latest state (ages measured now)."""
        pos = self._position
        nan = math.nan
        return VehicleState(
            sysid=self.sysid or 0,
            autopilot=self.autopilot.name if self.autopilot else "",
            lat_deg=pos.lat_deg if pos else nan,
            lon_deg=pos.lon_deg if pos else nan,
            alt_m=pos.alt_m if pos else nan,
            relative_alt_m=pos.relative_alt_m if pos else nan,
            vel_ned_mps=pos.vel_ned_mps if pos else (nan, nan, nan),
            heading_deg=pos.heading_deg if pos else nan,
            armed=self._armed,
            mode=self.mode,
            landed_state=self._landed_state,
            system_status=self._system_status,
            home=self._home,
            ready_to_arm=self._ready_to_arm,
            position_stamp_s=self._position_stamp_s,
            heartbeat_age_s=self._loop.time() - self._heartbeat_wall,
            link_alive=self._link_alive,
            gps_fix_type=self._gps_fix_type,
            ekf_ready=self._ekf_ready,
        )

    @property
    def mode(self) -> str:
        if self.autopilot is None or self._custom_mode is None:
            return ""
        return self.autopilot.mode_name(self._custom_mode)

    @property
    def adsb_tracks(self) -> dict[int, AdsbTrack]:
        """Traffic the vehicle reported recently, by ICAO address (stale tracks dropped)."""
        return self._adsb.since(time.time() - self._wall(ADSB_EXPIRE_S))

    def on_adsb(self, callback: Callable[[AdsbTrack], None]) -> Callable[[], None]:
        """Call ``callback(track)`` for every ADSB_VEHICLE report; returns a remover."""
        self._adsb_callbacks.append(callback)

        def remove() -> None:
            if callback in self._adsb_callbacks:
                self._adsb_callbacks.remove(callback)
        return remove

    @property
    def setpoint(self) -> VelocitySetpoint:
        return self._setpoint

    @property
    def velocity_control(self) -> bool:
        """True while the agent flies the vehicle by velocity setpoints."""
        return self._velocity_control

    async def wait_for(self, predicate: Callable[[VehicleState], bool], timeout_s: float,
                       what: str = "condition") -> VehicleState:
        """Wait (``timeout_s`` wall seconds) until ``predicate(state)`` holds; return that state."""
        deadline = self._loop.time() + timeout_s
        while True:
            state = self.state
            if predicate(state):
                return state
            remaining = deadline - self._loop.time()
            if remaining <= 0:
                raise VehicleTimeout(f"vehicle {self.sysid}: {what} not reached in {timeout_s:.1f} s "
                                     f"(mode {state.mode}, armed {state.armed}, "
                                     f"rel alt {state.relative_alt_m:.1f} m){self._statustext_hint()}")
            fut = self._loop.create_future()
            self._waiters.add(fut)
            try:
                await asyncio.wait_for(fut, remaining)
            except asyncio.TimeoutError:
                pass
            finally:
                self._waiters.discard(fut)

    def _notify(self) -> None:
        for fut in self._waiters:
            if not fut.done():
                fut.set_result(None)

    def _wall(self, vehicle_s: float, floor_s: float = 0.0) -> float:
        return max(floor_s, vehicle_s / self.speedup)

    # ------------------------------------------------------------------ intake --

    def _target(self) -> tuple[int, int]:
        return self.sysid or 0, self.compid or 0

    def _from_vehicle_system(self, msg) -> bool:
        return self.sysid is None or msg.get_srcSystem() == self.sysid

    def _from_autopilot(self, msg) -> bool:
        return msg.get_srcSystem() == self.sysid and msg.get_srcComponent() == self.compid

    def _on_heartbeat(self, msg) -> None:
        if msg.autopilot == MAV_AUTOPILOT_INVALID:
            return  # a GCS, companion or peripheral, not a flight controller
        if self.sysid is None:
            if self._target_sysid is not None and msg.get_srcSystem() != self._target_sysid:
                return
            try:
                self.autopilot = autopilot_for(msg.autopilot)
            except UnsupportedAutopilot as exc:
                if not self._locked.done():
                    self._locked.set_exception(exc)
                return
            self.sysid, self.compid = msg.get_srcSystem(), msg.get_srcComponent()
            log.info("vehicle %d: %s on %s", self.sysid, self.autopilot.name, self.link.url)
        if not self._from_autopilot(msg):
            return
        self._heartbeat_wall = self._loop.time()
        self._armed = bool(msg.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
        previous_mode, self._custom_mode = self._custom_mode, int(msg.custom_mode)
        self._system_status = int(msg.system_status)
        if (self._link_alive and previous_mode is not None and previous_mode != self._custom_mode
                and not self._mode_lock.locked()):
            self._mode_changed_elsewhere(previous_mode)
        if not self._link_alive:
            self._link_alive = True
            if self._locked.done():
                log.info("vehicle %d: link back", self.sysid)
                self._start_recovery()
            else:
                self._locked.set_result(None)
        self._notify()

    def _mode_changed_elsewhere(self, previous_mode: int) -> None:
        """A mode change the agent did not command (a pilot, a ground station, a failsafe):
        it wins. Velocity control ends and no earlier mode is restored over it later."""
        log.info("vehicle %d: mode %s -> %s, not commanded by the agent", self.sysid,
                 self.autopilot.mode_name(previous_mode), self.mode)
        self._wanted_mode = None
        if self._velocity_control:
            self._velocity_control = False
            self._spawn(self._streamer.stop())

    def _on_global_position(self, msg) -> None:
        if not self._from_autopilot(msg):
            return
        # The stream is alive even without a fix (0, 0): no reason to ask for it again.
        self._position_wall = self._loop.time()
        boot_ms = int(msg.time_boot_ms)
        if boot_ms + 1000 < self._boot_ms and self._locked.done():
            log.warning("vehicle %d: boot time went back (%d -> %d ms): it rebooted",
                        self.sysid, self._boot_ms, boot_ms)
            # A flight controller boots disarmed. Its position can come before its first
            # HEARTBEAT: until then the last one's "armed" would put a flying UAV where the
            # rebooted one stands on the ground.
            self._armed = False
            self._start_recovery()
        self._boot_ms = boot_ms
        pos = position_from_global_position_int(msg)
        if pos is None:
            return
        self._position = pos
        self._position_stamp_s = time.time()
        self._notify()

    def _on_local_position(self, msg) -> None:
        pos = self._position
        if not self._from_autopilot(msg) or pos is None:
            return
        # Pair it with a global position of (nearly) the same instant: the local frame's z = 0
        # is at AMSL altitude alt + z. Smoothed, since the two are sampled apart.
        if abs(int(msg.time_boot_ms) - pos.time_boot_ms) > 150 or not math.isfinite(msg.z):
            return
        origin_alt_m = pos.alt_m + float(msg.z)
        if self._local_origin_alt_m is None or abs(origin_alt_m - self._local_origin_alt_m) > 5.0:
            self._local_origin_alt_m = origin_alt_m  # first sample, or the EKF origin moved
        else:
            self._local_origin_alt_m += 0.2 * (origin_alt_m - self._local_origin_alt_m)

    def _on_extended_sys_state(self, msg) -> None:
        if self._from_autopilot(msg):
            try:
                self._landed_state = LandedState(msg.landed_state)
            except ValueError:
                self._landed_state = LandedState.UNDEFINED
            self._notify()

    def _on_sys_status(self, msg) -> None:
        if self._from_autopilot(msg) and msg.onboard_control_sensors_present & MAV_SYS_STATUS_PREARM_CHECK:
            self._ready_to_arm = bool(msg.onboard_control_sensors_health & MAV_SYS_STATUS_PREARM_CHECK)

    def _on_gps_raw(self, msg) -> None:
        if self._from_autopilot(msg) and 0 <= msg.fix_type <= 8:
            self._gps_fix_type = int(msg.fix_type)

    def _on_estimator_status(self, msg) -> None:
        if self._from_autopilot(msg):
            self._ekf_ready = estimator_position_ok(int(msg.flags))

    def _on_home_position(self, msg) -> None:
        if self._from_autopilot(msg):
            home = home_from_home_position(msg)
            if home is not None:
                self._home = home
                self._notify()

    def _on_statustext(self, msg) -> None:
        if msg.get_srcSystem() == self.sysid:
            text = msg.text.decode("ascii", "replace") if isinstance(msg.text, bytes) else str(msg.text)
            self._statustext.append((self._loop.time(), int(msg.severity), text.rstrip("\x00")))

    def _on_autopilot_version(self, msg) -> None:
        if not self._from_autopilot(msg):
            return
        if msg.capabilities & CAP_PARAM_ENCODE_BYTEWISE:
            self._param_bytewise = True
        elif msg.capabilities & CAP_PARAM_ENCODE_C_CAST:
            self._param_bytewise = False
        self._version_seen.set()

    def _on_adsb_vehicle(self, msg) -> None:
        if msg.get_srcSystem() != self.sysid:
            return
        track = track_from_adsb_vehicle(msg, time.time())
        if track is None:
            return
        self._adsb.put(track.icao_address, track)
        for callback in list(self._adsb_callbacks):
            try:
                callback(track)
            except Exception:
                log.exception("ADS-B callback failed")

    def _latest_statustext(self) -> str:
        recent = [t for stamp, _, t in self._statustext if self._loop.time() - stamp < 5.0]
        return recent[-1] if recent else ""

    def _statustext_hint(self) -> str:
        text = self._latest_statustext()
        return f"; vehicle says {text!r}" if text else ""

    # ------------------------------------------------------------------ background --

    async def _monitor(self) -> None:
        """Our heartbeat, link-loss detection and stream upkeep, ticking in vehicle time."""
        tick_s = self._wall(HEARTBEAT_PERIOD_S / 4, MIN_TICK_WALL_S)
        next_heartbeat = self._loop.time()
        while True:
            now = self._loop.time()
            if now >= next_heartbeat:
                self.link.send(self.link.mav.heartbeat_encode(
                    MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE))
                next_heartbeat = now + self._wall(HEARTBEAT_PERIOD_S)
            if self._link_alive and now - self._heartbeat_wall > self._wall(LINK_TIMEOUT_S, MIN_LINK_TIMEOUT_WALL_S):
                self._link_alive = False
                log.warning("vehicle %s: link lost (no HEARTBEAT for %.1f s)", self.sysid, now - self._heartbeat_wall)
            stale_s = self._wall(POSITION_STALE_S, MIN_LINK_TIMEOUT_WALL_S)
            if (self._link_alive and now - self._position_wall > stale_s
                    and now - self._last_stream_request_wall > stale_s):
                self._start_stream_request()
            self._notify()
            await asyncio.sleep(tick_s)

    def _start_stream_request(self) -> None:
        if self._streams is None or self._streams.done():
            self._streams = self._spawn(self._request_streams())

    def _start_recovery(self) -> None:
        if self._recovery is None or self._recovery.done():
            self._recovery = self._spawn(self._recover())

    async def _recover(self) -> None:
        self._start_stream_request()
        await self._streams
        self._spawn(self._request_once())
        wanted = self._wanted_mode
        if wanted is None or self.mode == wanted:
            return
        log.info("vehicle %d: restoring mode %s (now %s)", self.sysid, wanted, self.mode)
        try:
            if self._velocity_control:
                await self._until_accepted(self._enter_velocity_mode, READY_TIMEOUT_S, wanted)
            else:
                await self._until_accepted(lambda: self._set_mode(wanted), READY_TIMEOUT_S, wanted)
        except VehicleError as exc:
            log.warning("vehicle %d: could not restore mode %s: %s", self.sysid, wanted, exc)

    async def _request_streams(self) -> None:
        """SET_MESSAGE_INTERVAL for what the agent reads; REQUEST_DATA_STREAM if refused or
        if no position follows (older firmware, or a link that drops commands)."""
        self._last_stream_request_wall = self._loop.time()
        interval_ok = True
        for request in self.autopilot.streams():
            interval_us = 1e6 / request.rate_hz  # vehicle time
            try:
                await self.commands.long(CMD_SET_MESSAGE_INTERVAL, (request.msg_id, interval_us),
                                         timeout_s=0.5, retries=2)
            except CommandError as exc:
                log.debug("vehicle %d: SET_MESSAGE_INTERVAL(%d): %s", self.sysid, request.msg_id, exc)
                if isinstance(exc, CommandTimeout):
                    interval_ok = False  # no answer at all: the rest would time out as well
                    break
                if request.essential:
                    interval_ok = False
        if not interval_ok:
            self._request_data_streams()
        asked_at = self._loop.time()
        try:
            await self.wait_for(lambda s: self._position_wall > asked_at, self._wall(2.0, 1.0), "position stream")
        except VehicleTimeout:
            if interval_ok:
                log.info("vehicle %d: no position after SET_MESSAGE_INTERVAL; trying REQUEST_DATA_STREAM",
                         self.sysid)
                self._request_data_streams()
        self._last_stream_request_wall = self._loop.time()

    def _request_data_streams(self) -> None:
        sysid, compid = self._target()
        for stream_id, rate_hz in DATA_STREAMS:
            self.link.send(self.link.mav.request_data_stream_encode(sysid, compid, stream_id, int(rate_hz), 1))

    async def _request_once(self) -> None:
        """HOME_POSITION and AUTOPILOT_VERSION, each asked for once (both also arrive unasked)."""
        for msg_id in (MSG_HOME_POSITION, MSG_AUTOPILOT_VERSION):
            try:
                await self.commands.long(CMD_REQUEST_MESSAGE, (msg_id,), timeout_s=0.5, retries=2)
            except CommandRejected as exc:
                if msg_id == MSG_AUTOPILOT_VERSION and exc.result == MAV_RESULT_UNSUPPORTED:
                    with contextlib.suppress(CommandError):
                        await self.commands.long(CMD_REQUEST_AUTOPILOT_CAPABILITIES, (1,), timeout_s=0.5)
            except CommandError as exc:
                log.debug("vehicle %d: REQUEST_MESSAGE(%d): %s", self.sysid, msg_id, exc)

    # ------------------------------------------------------------------ modes --

    async def set_mode(self, name: str) -> None:
        """Switch to the autopilot's mode ``name`` (e.g. "GUIDED", "AUTO.LOITER") and wait
        for the HEARTBEAT to show it. The mode is restored after a lost link."""
        self._require_autopilot().custom_mode(name)  # unknown names fail before anything is sent
        name = name.upper()
        if name != self.autopilot.velocity_mode:
            await self._stop_velocity_control()
        self._wanted_mode = name
        await self._set_mode(name)

    async def _set_mode(self, name: str) -> None:
        async with self._mode_lock:  # mode changes seen meanwhile are ours, not "elsewhere"
            await self._switch_mode(name)

    async def _switch_mode(self, name: str) -> None:
        autopilot = self._require_autopilot()
        if self.mode == name:
            return
        params = autopilot.do_set_mode_params(name)
        for attempt in range(2):
            try:
                await self.commands.long(CMD_DO_SET_MODE, params)
            except (CommandTimeout, CommandRejected) as exc:
                if isinstance(exc, CommandRejected) and exc.result != MAV_RESULT_UNSUPPORTED:
                    raise
                # firmware without DO_SET_MODE: the legacy SET_MODE message, confirmed by heartbeat
                self.link.send(self.link.mav.set_mode_encode(self.sysid, int(params[0]),
                                                             autopilot.custom_mode(name)))
            try:
                await self.wait_for(lambda s: s.mode == name, self._wall(MODE_CONFIRM_S, MIN_CONFIRM_WALL_S),
                                    f"mode {name}")
                return
            except VehicleTimeout:
                if attempt == 1:
                    raise CommandTimeout(f"vehicle {self.sysid}: mode stays {self.mode}, not {name}"
                                         f"{self._statustext_hint()}") from None

    def _require_autopilot(self) -> Autopilot:
        if self.autopilot is None:
            raise VehicleError("not connected to a vehicle yet")
        return self.autopilot

    # ------------------------------------------------------------------ arming --

    async def arm(self, *, timeout_s: float = READY_TIMEOUT_S) -> None:
        """Arm, retrying while the vehicle refuses (pre-arm checks still running) for up to
        ``timeout_s`` vehicle seconds; returns once the HEARTBEAT says armed."""
        if self._armed:
            return
        await self._until_accepted(lambda: self.commands.long(CMD_ARM_DISARM, (1,)), timeout_s, "arming")
        await self.wait_for(lambda s: s.armed, self._wall(MODE_CONFIRM_S, MIN_CONFIRM_WALL_S), "armed")

    async def _until_accepted(self, action, timeout_s: float, what: str):
        """Run ``action()`` until the vehicle stops refusing it (a vehicle that just booted
        refuses arming and position modes until its GPS and EKF are ready)."""
        deadline = self._loop.time() + self._wall(timeout_s, 2.0)
        while True:
            try:
                return await action()
            except CommandRejected as exc:
                if exc.result == MAV_RESULT_UNSUPPORTED or self._loop.time() >= deadline:
                    raise
                log.info("vehicle %d: %s refused (%s); retrying", self.sysid, what, exc)
                await asyncio.sleep(self._wall(ARM_RETRY_PERIOD_S, 0.1))

    async def disarm(self, *, force: bool = False) -> None:
        """Disarm (``force`` also in flight: the vehicle falls). Stops velocity control."""
        await self._stop_velocity_control()
        await self.commands.long(CMD_ARM_DISARM, (0, FORCE_DISARM_MAGIC if force else 0))
        await self.wait_for(lambda s: not s.armed, self._wall(MODE_CONFIRM_S, MIN_CONFIRM_WALL_S), "disarmed")

    # ------------------------------------------------------------------ flight commands --

    async def takeoff(self, alt_m: float, *, wait: bool = True, timeout_s: float = 60.0) -> None:
        """Arm if needed and climb to ``alt_m`` above home. With ``wait``, return when the
        vehicle is within max(0.5 m, 10 %) of it (``timeout_s`` vehicle seconds).

        On the ground this is the autopilot's own takeoff. In the air (a takeoff sent while the
        vehicle lands, or to another altitude) it is velocity control to that altitude where
        the vehicle is: ArduCopter refuses its takeoff command unless landed. A vehicle that
        touches down before it climbs (ArduCopter then flies no GUIDED target) takes off again
        from the ground."""
        if not (math.isfinite(alt_m) and alt_m > 0):
            raise ValueError(f"takeoff altitude must be a positive number of metres, got {alt_m!r}")
        self._require_autopilot()
        tolerance_m = takeoff_tolerance_m(alt_m)
        deadline_s = self._loop.time() + self._wall(timeout_s, 5.0)
        state = self.state
        if state.in_air:
            await self.start_velocity_control()
            self.set_velocity_ned((0.0, 0.0, 0.0), alt_m=state.alt_m - state.relative_alt_m + alt_m)
            if not wait:
                return
            state = await self.wait_for(
                lambda s: abs(s.relative_alt_m - alt_m) <= tolerance_m or not s.in_air,
                deadline_s - self._loop.time(), f"climb to {alt_m:g} m")
            if state.in_air:
                return
        await self._takeoff_from_ground(alt_m)
        if wait:
            await self.wait_for(lambda s: s.relative_alt_m >= alt_m - tolerance_m,
                                deadline_s - self._loop.time(), f"takeoff to {alt_m:g} m")

    async def _takeoff_from_ground(self, alt_m: float) -> None:
        autopilot = self._require_autopilot()
        await self._stop_velocity_control()
        self._wanted_mode = None  # the autopilot's own takeoff sequence decides the modes now
        if autopilot.takeoff_mode is not None:
            await self._until_accepted(lambda: self._set_mode(autopilot.takeoff_mode), READY_TIMEOUT_S,
                                      autopilot.takeoff_mode)
        if not self._armed:
            pre_arm = autopilot.pre_arm_mode(self.mode)
            if pre_arm is not None:
                await self._set_mode(pre_arm)
            await self.arm()
        home_alt = self._home.alt_m if self._home is not None else None
        param7 = autopilot.takeoff_param7(alt_m, home_alt)
        if math.isnan(param7):
            await self.set_param("takeoff_alt_m", alt_m)
        nan = math.nan
        await self.commands.long(CMD_NAV_TAKEOFF, (0, 0, 0, nan, nan, nan, param7))

    async def hold(self) -> None:
        """Stop and hold position in the autopilot's own hold mode."""
        autopilot = self._require_autopilot()
        await self._stop_velocity_control()
        error: VehicleError | None = None
        for mode in autopilot.hold_modes:
            self._wanted_mode = mode
            try:
                await self._set_mode(mode)
                return
            except VehicleError as exc:
                error = exc
        raise error

    async def land(self) -> None:
        await self.set_mode(self._require_autopilot().land_mode)

    async def rtl(self) -> None:
        await self.set_mode(self._require_autopilot().rtl_mode)

    # ------------------------------------------------------------------ velocity control --

    def set_velocity_ned(self, vel_ned_mps, accel_ned_mps2=None, alt_m: float | None = None) -> None:
        """Set the velocity setpoint (NED m/s), with optional acceleration feed-forward
        (NED m/s^2) and altitude to hold (AMSL m). Sent at once if velocity control is on,
        and re-sent in the background until replaced. Raises ValueError on non-finite input."""
        self._setpoint = make_setpoint(vel_ned_mps, accel_ned_mps2, alt_m)
        self._streamer.kick()

    async def start_velocity_control(self) -> None:
        """Hand the vehicle to velocity setpoints: GUIDED on ArduPilot; on PX4 setpoints stream
        for over a second first, then OFFBOARD. Until :meth:`set_velocity_ned` says otherwise
        the setpoint is zero velocity at the current altitude. The vehicle must be flying."""
        self._require_autopilot()
        if not self._velocity_control:
            alt_m = self._position.alt_m if self._position is not None else None
            self._setpoint = VelocitySetpoint((0.0, 0.0, 0.0), None, alt_m)
        self._velocity_control = True
        self._wanted_mode = self.autopilot.velocity_mode
        try:
            await self._enter_velocity_mode()
        except BaseException:
            await self._stop_velocity_control()
            raise

    async def stop_velocity_control(self) -> None:
        """Stop streaming setpoints (the autopilot then holds or fails safe by itself: prefer
        :meth:`hold`, :meth:`land` or :meth:`rtl`, which also stop streaming)."""
        await self._stop_velocity_control()

    async def _enter_velocity_mode(self) -> None:
        autopilot = self._require_autopilot()
        async with self._mode_lock:  # the vehicle may still finish its takeoff meanwhile
            self._streamer.start()
            prestream_wall_s = self._wall(autopilot.velocity_prestream_s)
            if prestream_wall_s > 0:
                # PX4 takes OFFBOARD only after setpoints have streamed a while: a rule about time.
                await asyncio.sleep(self._streamer.period_s)
                remaining = prestream_wall_s - self._streamer.streaming_for_s()
                if remaining > 0:
                    await asyncio.sleep(remaining)
            await self._switch_mode(autopilot.velocity_mode)

    async def _stop_velocity_control(self) -> None:
        self._velocity_control = False
        await self._streamer.stop()

    @property
    def setpoints_sent(self) -> int:
        return self._streamer.sent

    def _send_setpoint(self) -> None:
        if self.sysid is None:
            return
        autopilot = self.autopilot
        sp = self._setpoint
        vx, vy, vz = sp.vel_ned_mps
        z = 0.0
        with_altitude = False
        if sp.alt_m is not None:
            if autopilot.altitude_with_velocity and self._local_origin_alt_m is not None:
                z = self._local_origin_alt_m - sp.alt_m  # local NED z of that AMSL altitude
                with_altitude = True
            elif self._position is not None:
                vz = altitude_hold_vz(vz, self._position.alt_m, sp.alt_m)
        ax, ay, az = sp.accel_ned_mps2 or (0.0, 0.0, 0.0)
        mask = autopilot.velocity_type_mask(with_accel=sp.accel_ned_mps2 is not None, with_altitude=with_altitude)
        time_boot_ms = int((self._loop.time() - self._t0) * 1000) & 0xFFFFFFFF
        self.link.send(self.link.mav.set_position_target_local_ned_encode(
            time_boot_ms, self.sysid, self.compid, MAV_FRAME_LOCAL_NED, mask,
            0.0, 0.0, z, vx, vy, vz, ax, ay, az, 0.0, 0.0))

    # ------------------------------------------------------------------ parameters --

    def _param_candidates(self, name: str) -> tuple[str, ...]:
        return self._require_autopilot().param_candidates(name)

    def _bytewise(self) -> bool:
        if self._param_bytewise is not None:
            return self._param_bytewise
        return self._require_autopilot().param_bytewise

    async def read_param(self, name: str) -> float:
        """A parameter's value, under whichever of its names the vehicle has (e.g.
        "SYSID_THISMAV", "MAV_SYSID" or the concept "sysid")."""
        await self._await_version()
        return (await self.params.read(name)).value

    async def set_param(self, name: str, value: float) -> float:
        """Set a parameter (under the name the vehicle has); returns the value it echoed."""
        await self._await_version()
        return (await self.params.write(name, value)).value

    async def _await_version(self) -> None:
        # The encoding of integer parameters is in AUTOPILOT_VERSION; give it a moment.
        with contextlib.suppress(asyncio.TimeoutError):
            await asyncio.wait_for(self._version_seen.wait(), 1.0)
