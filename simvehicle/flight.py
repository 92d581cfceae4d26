"""The flight logic of one vehicle: arming, modes, takeoff, landing, guided setpoints, missions.

A :class:`FlightController` owns one row of the :class:`~simvehicle.fleet.Fleet` and, once
per simulation step, decides what the row should track. Times are simulated seconds since
boot. What it has to tell the outside world (STATUSTEXT, reached items, mode changes) goes
through the :class:`FlightEvents` it is given; it does no I/O itself.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from simvehicle import mission as mi
from simvehicle.autopilots.base import (
    RESULT_ACCEPTED, RESULT_DENIED, RESULT_FAILED, Behaviour, Flavour, Mode,
)
from simvehicle.fleet import Fleet
from simvehicle.params import ParamStore

FORCE_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2 that skips the checks
LANDED_STATE_ON_GROUND, LANDED_STATE_IN_AIR, LANDED_STATE_TAKEOFF, LANDED_STATE_LANDING = 1, 2, 3, 4
MISSION_STATE_NO_MISSION, MISSION_STATE_NOT_STARTED, MISSION_STATE_ACTIVE = 1, 2, 3
MISSION_STATE_PAUSED, MISSION_STATE_COMPLETE = 4, 5
SEVERITY_CRITICAL, SEVERITY_WARNING, SEVERITY_NOTICE, SEVERITY_INFO = 2, 4, 5, 6

TAKEOFF_DONE_M = 0.25       # within this of the takeoff altitude the takeoff is complete
LAND_SLOW_BELOW_M = 10.0    # final descent at the land speed below this height
AIRBORNE_ABOVE_M = 0.3      # landed detection: below this and not climbing
TOUCHDOWN_CONFIRM_S = 1.0
MAX_YAW_RATE_RADPS = math.radians(90.0)
BRAKED_MPS = 0.1            # braking ends, and holding starts, below this ground speed


class FlightEvents(Protocol):
    """What the flight logic reports; the MAVLink side turns these into messages."""

    def statustext(self, severity: int, text: str) -> None: ...
    def mission_item_reached(self, seq: int) -> None: ...
    def mission_current_changed(self) -> None: ...
    def home_changed(self) -> None: ...


@dataclass(frozen=True)
class Setpoint:
    """A decoded SET_POSITION_TARGET_*: fleet-frame NED position, NED velocity and acceleration
    (None where the type_mask ignores them; per axis as NaN for PX4), yaw and yaw rate."""

    pos_ned_m: np.ndarray | None
    vel_ned_mps: np.ndarray | None
    acc_ned_mps2: np.ndarray | None
    yaw_rad: float | None
    yaw_rate_radps: float | None
    type_mask: int


def _wrap_pi(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


class FlightController:
    """Modes, arming and navigation of one simulated vehicle (row ``row`` of ``fleet``)."""

    def __init__(self, flavour: Flavour, params: ParamStore, fleet: Fleet, row: int,
                 missions: mi.MissionStore, events: FlightEvents) -> None:
        self.flavour = flavour
        self.params = params
        self.fleet = fleet
        self.row = row
        self.missions = missions
        self.events = events
        self.time_s = 0.0
        self.mode: Mode = flavour.mode(flavour.boot_mode)
        self.armed = False
        self.auto_armed = False          # ArduCopter: a takeoff or MISSION_START happened
        self.gps_fix = False
        self.ekf_origin: tuple[float, float, float] | None = None   # global, set at first fix
        self.ekf_origin_ned = np.zeros(3)
        self.home: tuple[float, float, float] | None = None
        self.home_ned = np.zeros(3)
        self.landed_state = LANDED_STATE_ON_GROUND
        self.yaw_rad = 0.0
        self.yaw_rate_radps = 0.0
        self._yaw_target: float | None = None
        self._yaw_rate_cmd: float | None = None
        self._takeoff_down_m: float | None = None
        self._last_setpoint_s = -math.inf
        self._last_any_setpoint_s = -math.inf  # applied or not (PX4 watches the stream)
        self._setpoint_needs_refresh = False   # velocity/accel setpoints expire
        self._accel_only = False
        self._received_setpoint: Setpoint | None = None
        self._mode_before_auto: Mode | None = None
        self._ground_since_s: float | None = None
        self._touchdown_since_s: float | None = None
        self._phase = ""                       # sub-state of RTL / LAND / mission items
        self._braking = False
        self._speed_override_mps: float | None = None
        self.mission_state = MISSION_STATE_NO_MISSION
        self._item_started = False
        self._item_wait_until_s: float | None = None
        self._jump_counts: dict[int, int] = {}
        self._failsafe_active = False
        self.battery_consumed_mah = 0.0
        self._apply_limits()
        self._hold_here()
        self.mission_seq = self._first_item

    # ------------------------------------------------------------------ state helpers
    @property
    def pos(self) -> np.ndarray:
        return self.fleet.pos[self.row]

    @property
    def vel(self) -> np.ndarray:
        return self.fleet.vel[self.row]

    @property
    def flying(self) -> bool:
        return self.landed_state != LANDED_STATE_ON_GROUND

    @property
    def height_m(self) -> float:
        """Height above the ground under the vehicle."""
        return float(self.fleet.ground[self.row] - self.pos[2])

    @property
    def _first_item(self) -> int:
        """Index of the first mission item flown (ArduPilot's item 0 is home)."""
        return 1 if self.flavour.mission_home_at_zero else 0

    def prearm_ok(self) -> bool:
        return self.gps_fix and self.home is not None

    def _cruise_speed(self) -> float:
        if self._speed_override_mps is not None:
            return self._speed_override_mps
        return self.params.si("wp_speed_mps")

    def _apply_limits(self) -> None:
        """Copy the speed and acceleration parameters into the fleet row.

        Parameters are taken as a real autopilot would, but the physics needs positive limits
        and a finite wind: out-of-range values are bounded here so that no PARAM_SET can make
        the simulation diverge.
        """
        f, i, p = self.fleet, self.row, self.params

        def bounded(role: str, lo: float, hi: float) -> float:
            value = p.si(role)
            return min(max(value, lo), hi) if math.isfinite(value) else lo

        f.max_up[i] = bounded("speed_up_mps", 0.1, 50.0)
        f.max_down[i] = bounded("speed_down_mps", 0.1, 50.0)
        f.accel_xy[i] = bounded("accel_xy_mps2", 0.1, 50.0)
        f.accel_z[i] = bounded("accel_z_mps2", 0.1, 50.0)
        f.tau[i] = bounded("velocity_time_constant_s", 0.05, 5.0)
        max_xy = bounded("max_speed_xy_mps", 0.1, 50.0)
        cruise = min(max(self._cruise_speed(), 0.1), 50.0)
        behaviour = self.mode.behaviour
        if behaviour in (Behaviour.AUTO, Behaviour.RTL):
            f.max_xy[i] = min(cruise, max_xy)
        elif behaviour is Behaviour.GUIDED and self._speed_override_mps is not None:
            f.max_xy[i] = cruise
        else:
            f.max_xy[i] = max(max_xy, cruise)
        wind = bounded("wind_speed_mps", 0.0, 50.0)
        from_rad = math.radians(bounded("wind_from_deg", -360.0, 360.0))
        # The wind blows *from* SIM_WIND_DIR, so it moves air towards the opposite bearing.
        f.wind_mean[i] = (-wind * math.cos(from_rad), -wind * math.sin(from_rad), 0.0)
        f.wind_sigma[i] = bounded("wind_turbulence_mps", 0.0, 20.0)

    def params_changed(self) -> None:
        self._apply_limits()

    def _hold_at(self, target_ned: np.ndarray, track_z: bool = True) -> None:
        self._braking = False
        f, i = self.fleet, self.row
        f.target[i] = target_ned
        f.track_xy[i] = True
        f.track_z[i] = track_z
        f.vel_ff[i] = 0.0
        f.acc_ff[i] = 0.0

    def _hold_here(self) -> None:
        self._hold_at(self.pos.copy())

    def _brake(self) -> None:
        """Stop, then hold where the vehicle came to rest (ArduCopter's BRAKE, LOITER entry,
        guided timeout; PX4's Hold): horizontal velocity to zero, altitude kept."""
        f, i = self.fleet, self.row
        self._hold_at(self.pos.copy())
        f.track_xy[i] = False
        self._braking = True

    def _check_braking(self) -> None:
        if self._braking and math.hypot(self.vel[0], self.vel[1]) < BRAKED_MPS:
            self._braking = False
            target = self.fleet.target[self.row].copy()
            target[:2] = self.pos[:2]
            self._hold_at(target)

    # ------------------------------------------------------------------ modes
    def set_mode(self, mode: Mode, *, commanded: bool = True) -> int:
        """Switch to ``mode``; returns a MAV_RESULT. ``commanded`` is False for the
        vehicle's own changes (takeoff done, failsafe, landing), which are never refused."""
        if mode == self.mode:
            return RESULT_ACCEPTED
        if commanded:
            refusal = self._mode_refusal(mode)
            if refusal:
                self.events.statustext(SEVERITY_WARNING, refusal)
                return self.flavour.mode_refused_result
        previous = self.mode
        if mode.behaviour in (Behaviour.TAKEOFF, Behaviour.LAND, Behaviour.RTL) \
                and previous.behaviour not in (Behaviour.TAKEOFF, Behaviour.LAND, Behaviour.RTL):
            self._mode_before_auto = previous
        elif commanded:
            self._mode_before_auto = None
        self.mode = mode
        self._phase = ""
        self._failsafe_active = self._failsafe_active and not commanded
        self._enter(mode)
        self._apply_limits()
        return RESULT_ACCEPTED

    def _mode_refusal(self, mode: Mode) -> str:
        b = mode.behaviour
        if b is Behaviour.MANUAL and self.flavour.manual_needs_rc:
            return f"{mode.name}: no RC, mode not available"
        if not self.gps_fix and b is not Behaviour.MANUAL:
            return f"{mode.name}: requires position"
        if b is Behaviour.GUIDED and self.flavour.offboard_min_rate_hz is not None \
                and not self._setpoint_stream_alive():
            return "Switching to Offboard is currently not available"
        if b is Behaviour.AUTO:
            items = self._mission_items()
            first = self._first_item
            if len(items) <= first:
                return "Auto: no mission"
            if self.flavour.needs_takeoff_command and self.armed and not self.flying \
                    and not any(it.command == mi.NAV_TAKEOFF for it in items[first:first + 1]):
                return "Auto: Missing Takeoff Cmd"
        return ""

    def _enter(self, mode: Mode) -> None:
        b = mode.behaviour
        if self.landed_state == LANDED_STATE_LANDING:
            self.landed_state = LANDED_STATE_IN_AIR  # the landing modes say LANDING again as they run
        self._takeoff_down_m = None if b is not Behaviour.TAKEOFF else self._takeoff_down_m
        if b in (Behaviour.HOLD, Behaviour.MANUAL):
            self._brake()  # BRAKE, LOITER and Hold stop where they are; no RC to steer
        elif b is Behaviour.GUIDED:
            self._brake()  # until the first setpoint, hold where it stops
            self._setpoint_needs_refresh = False
            self._accel_only = False
            if self.flavour.offboard_min_rate_hz is not None and self._received_setpoint is not None:
                self.setpoint(self._received_setpoint)  # PX4 flies the stream it was offered
        elif b is Behaviour.AUTO:
            self._item_started = False
            if self.mission_state in (MISSION_STATE_NO_MISSION, MISSION_STATE_COMPLETE):
                self.mission_seq = self._first_item
                self._jump_counts.clear()
                self.events.mission_current_changed()
            self.mission_state = MISSION_STATE_ACTIVE
        elif b is Behaviour.LAND:
            self._phase = "descend"
            self._hold_at(self.pos.copy(), track_z=False)
        elif b is Behaviour.RTL:
            self._phase = "climb"

    def _behaviour_mode(self, behaviour: Behaviour) -> Mode:
        return self.flavour.mode_for(behaviour)

    # ------------------------------------------------------------------ arming
    def arm(self, force: bool) -> int:
        if self.armed:
            return RESULT_ACCEPTED
        if not force:
            reason = ""
            if not self.gps_fix:
                reason = "PreArm: Need 3D Fix"
            elif not self.mode.armable:
                reason = "Arm: Mode not armable"
            elif self.mode.behaviour is Behaviour.AUTO and self.flavour.needs_takeoff_command \
                    and not int(self.params.si("auto_options", 0)) & 1:
                reason = "Arm: Mode not armable"
            elif self.mode.behaviour is Behaviour.GUIDED \
                    and self.flavour.offboard_min_rate_hz is not None \
                    and not self._setpoint_stream_alive():
                reason = "Arming denied: offboard signal lost"
            if reason:
                self.events.statustext(SEVERITY_CRITICAL, reason)
                return self.flavour.mode_refused_result
        self.armed = True
        self.auto_armed = False
        self.fleet.powered[self.row] = True
        self._ground_since_s = self.time_s
        self.set_home_here()
        self._hold_here()
        self.events.statustext(SEVERITY_INFO, "Arming motors")
        if self.mode.behaviour is Behaviour.GUIDED and self._received_setpoint is not None \
                and self.flavour.offboard_min_rate_hz is not None:
            self.setpoint(self._received_setpoint)  # armed in OFFBOARD: fly the stream at once
        return RESULT_ACCEPTED

    def disarm(self, force: bool) -> int:
        if not self.armed:
            return RESULT_ACCEPTED
        if self.flying and not force:
            self.events.statustext(SEVERITY_CRITICAL, "Disarm: vehicle is flying")
            return self.flavour.mode_refused_result
        self._disarm()
        return RESULT_ACCEPTED

    def _disarm(self) -> None:
        self.armed = False
        self.auto_armed = False
        self.fleet.powered[self.row] = False
        self._takeoff_down_m = None
        self._touchdown_since_s = None
        self.events.statustext(SEVERITY_INFO, "Disarming motors")
        if self.flavour.disarm_restores_mode and self._mode_before_auto is not None:
            restored, self._mode_before_auto = self._mode_before_auto, None
            self.set_mode(restored, commanded=False)

    def set_home_here(self) -> None:
        self.home = self.fleet.global_position(self.row)
        self.home_ned = self.pos.copy()
        self.events.home_changed()

    def set_home(self, lat_deg: float, lon_deg: float, alt_m: float) -> int:
        if not all(math.isfinite(v) for v in (lat_deg, lon_deg, alt_m)) or abs(lat_deg) > 90 \
                or abs(lon_deg) > 180:
            return RESULT_DENIED
        self.home = (lat_deg, lon_deg, alt_m)
        self.home_ned = self.fleet.to_ned(lat_deg, lon_deg, alt_m)
        self.events.home_changed()
        return RESULT_ACCEPTED

    # ------------------------------------------------------------------ commands
    def takeoff(self, alt_param: float) -> int:
        """MAV_CMD_NAV_TAKEOFF straight up from here (param7: ArduCopter metres above home,
        PX4 metres AMSL or NaN for MIS_TAKEOFF_ALT above home)."""
        if not self.armed or self.flying and self.flavour.needs_takeoff_command:
            self.events.statustext(SEVERITY_WARNING, "Takeoff: not armed or already flying")
            return self.flavour.mode_refused_result
        home_alt = self.home[2] if self.home else self.fleet.global_position(self.row)[2]
        if self.flavour.takeoff_alt_amsl:
            alt_amsl = alt_param if math.isfinite(alt_param) else home_alt + self.params.si("takeoff_alt_m")
        else:
            if not math.isfinite(alt_param) or alt_param <= 0.0:
                return RESULT_FAILED
            alt_amsl = home_alt + alt_param
        target_down = self._down_of_amsl(alt_amsl)
        if target_down >= self.pos[2] - 0.5:
            return RESULT_FAILED
        if self.flavour.needs_takeoff_command:
            if self.mode.behaviour is not Behaviour.GUIDED:
                self.events.statustext(SEVERITY_WARNING, "Takeoff: not in GUIDED")
                return RESULT_FAILED
            self.auto_armed = True
        else:
            result = self.set_mode(self._behaviour_mode(Behaviour.TAKEOFF))
            if result != RESULT_ACCEPTED:
                return result
        self._takeoff_down_m = target_down
        target = self.pos.copy()
        target[2] = target_down
        self._hold_at(target)
        self.landed_state = LANDED_STATE_TAKEOFF
        return RESULT_ACCEPTED

    def land(self) -> int:
        return self.set_mode(self._behaviour_mode(Behaviour.LAND))

    def return_to_launch(self) -> int:
        return self.set_mode(self._behaviour_mode(Behaviour.RTL))

    def change_speed(self, speed_type: float, speed_mps: float) -> int:
        if not math.isfinite(speed_mps):
            return RESULT_DENIED
        if speed_type not in (0, 1):
            return RESULT_ACCEPTED  # climb and descent speeds: accepted, not modelled
        if speed_mps == -2.0:
            self._speed_override_mps = None
        elif speed_mps > 0.0:
            self._speed_override_mps = min(speed_mps, max(self.params.si("max_speed_xy_mps"), 0.1))
        self._apply_limits()
        return RESULT_ACCEPTED

    def mission_start(self, first: float, last: float) -> int:
        del last  # the mission is flown to its end
        result = self.set_mode(self._behaviour_mode(Behaviour.AUTO))
        if result != RESULT_ACCEPTED:
            return result
        first_index = self._first_item
        if math.isfinite(first) and int(first) >= first_index and int(first) < len(self._mission_items()):
            self.set_mission_current(int(first))
        self.auto_armed = True
        return RESULT_ACCEPTED

    def set_mission_current(self, seq: int) -> bool:
        items = self._mission_items()
        if not 0 <= seq < len(items):
            return False
        if self.flavour.mission_home_at_zero and seq == 0:
            seq = 1
        self.mission_seq = seq
        self._item_started = False
        if self.mission_state == MISSION_STATE_COMPLETE:
            self.mission_state = MISSION_STATE_NOT_STARTED
        self.events.mission_current_changed()
        return True

    def mission_replaced(self) -> None:
        """A new mission was uploaded: restart it (ArduCopter and PX4 both reset the current
        item, unless flying it, where the index is kept if still valid)."""
        items = self._mission_items()
        first = self._first_item
        if len(items) <= first:
            self.mission_state = MISSION_STATE_NO_MISSION
            self.mission_seq = first
        elif self.mode.behaviour is Behaviour.AUTO and self.mission_seq < len(items):
            self._item_started = False
        else:
            self.mission_seq = first
            self.mission_state = MISSION_STATE_NOT_STARTED
        self._jump_counts.clear()
        self.events.mission_current_changed()

    def reposition(self, lat_deg: float, lon_deg: float, alt_m: float, change_mode: bool) -> int:
        """MAV_CMD_DO_REPOSITION: go to a point and hold there."""
        if not self.flying:
            return RESULT_DENIED
        b = self.mode.behaviour
        if self.flavour.reposition_holds:
            if b is not Behaviour.HOLD:
                if not change_mode:
                    return RESULT_DENIED
                self.set_mode(self._behaviour_mode(Behaviour.HOLD), commanded=False)
        elif b is not Behaviour.GUIDED:
            return RESULT_DENIED
        target = self.pos.copy()
        if math.isfinite(lat_deg) and math.isfinite(lon_deg):
            target[:2] = self.fleet.to_ned(lat_deg, lon_deg, 0.0)[:2]
        if math.isfinite(alt_m):
            target[2] = self._down_of_amsl(alt_m)
        self._hold_at(target)
        return RESULT_ACCEPTED

    def _down_of_amsl(self, alt_m: float) -> float:
        return float(self.fleet.origin[2] - alt_m)

    # ------------------------------------------------------------------ setpoints
    def _setpoint_stream_alive(self) -> bool:
        # PX4 offers OFFBOARD while setpoints come faster than 2 Hz: the last one is recent.
        return self.time_s - self._last_any_setpoint_s <= 1.0 / self.flavour.offboard_min_rate_hz

    def setpoint(self, sp: Setpoint) -> bool:
        """A SET_POSITION_TARGET_*; returns True when it is applied."""
        self._last_any_setpoint_s = self.time_s
        self._received_setpoint = sp
        if self.mode.behaviour is not Behaviour.GUIDED or not self.armed:
            return False
        if self.flavour.needs_takeoff_command and (not self.auto_armed or self._takeoff_down_m is not None
                                                   or self.landed_state == LANDED_STATE_ON_GROUND):
            return False  # ArduCopter: only after a takeoff completes, and not once landed
        self._last_setpoint_s = self.time_s
        self._braking = False
        f, i = self.fleet, self.row
        pos = sp.pos_ned_m
        vel = sp.vel_ned_mps
        acc = sp.acc_ned_mps2
        track = np.zeros(3, dtype=bool) if pos is None else np.isfinite(pos)
        f.target[i] = np.where(track, pos if pos is not None else 0.0, self.pos)
        f.track_xy[i] = bool(track[0] and track[1])
        f.track_z[i] = bool(track[2])
        f.vel_ff[i] = 0.0 if vel is None else np.nan_to_num(vel)
        f.acc_ff[i] = 0.0 if acc is None else np.nan_to_num(acc)
        self._accel_only = pos is None and vel is None and acc is not None
        # Position targets are kept; velocity and acceleration targets time out.
        self._setpoint_needs_refresh = vel is not None or acc is not None
        self._yaw_target = sp.yaw_rad
        self._yaw_rate_cmd = sp.yaw_rate_radps if sp.yaw_rad is None else None
        return True

    def _check_setpoint_timeout(self) -> None:
        timeout = self.params.si("setpoint_timeout_s")
        if self.flavour.offboard_min_rate_hz is not None:
            # PX4 watches the stream itself (COM_OF_LOSS_T), applied or not.
            if self.armed and self.time_s - self._last_any_setpoint_s > timeout:
                self.events.statustext(SEVERITY_WARNING, "Failsafe: offboard control lost, holding")
                self._failsafe_active = True
                self.set_mode(self._behaviour_mode(Behaviour.HOLD), commanded=False)
            return
        if self._setpoint_needs_refresh and self.time_s - self._last_setpoint_s > timeout:
            # ArduCopter's guided timeout: stop and hold, still in GUIDED.
            self._setpoint_needs_refresh = False
            self._accel_only = False
            self._yaw_rate_cmd = None
            self._brake()

    # ------------------------------------------------------------------ per-step logic
    def tick(self, time_s: float, gcs_silent_s: float | None) -> None:
        """Advance the logic to ``time_s`` (called before the fleet's physics step)."""
        dt = time_s - self.time_s
        self.time_s = time_s
        if not self.gps_fix and time_s >= self.params.si("gps_fix_delay_s"):
            self._first_fix()
        self._update_battery(dt)
        if self.armed:
            self._check_failsafe(gcs_silent_s)
        b = self.mode.behaviour
        if b is Behaviour.GUIDED and (self.armed or self.flavour.offboard_min_rate_hz is None):
            self._check_setpoint_timeout()
            if self._accel_only:
                self.fleet.vel_ff[self.row] = self.vel
        b = self.mode.behaviour
        if self._takeoff_down_m is not None:
            self._run_takeoff()
        elif b is Behaviour.AUTO and self.armed:
            self._run_mission()
        elif b is Behaviour.LAND and self.armed:
            self._run_land()
        elif b is Behaviour.RTL and self.armed:
            self._run_rtl()
        self._check_braking()
        self._update_landed()
        self._update_yaw(dt)

    def _first_fix(self) -> None:
        self.gps_fix = True
        self.ekf_origin = self.fleet.global_position(self.row)
        self.ekf_origin_ned = self.pos.copy()
        self.set_home_here()
        if self.flavour.gps_fix_text:
            self.events.statustext(SEVERITY_INFO, self.flavour.gps_fix_text)

    def _update_battery(self, dt: float) -> None:
        current_a = 12.0 if self.armed else 0.4
        self.battery_consumed_mah += current_a * dt / 3.6

    def battery_remaining(self) -> float:
        capacity = max(self.params.si("battery_capacity_mah", 5000.0), 1.0)
        return max(0.0, 1.0 - self.battery_consumed_mah / capacity)

    def _check_failsafe(self, gcs_silent_s: float | None) -> None:
        action = self.flavour.gcs_failsafe_actions.get(int(self.params.si("gcs_failsafe", 0)))
        if action is None or gcs_silent_s is None or not self.flying:
            return
        if gcs_silent_s <= self.params.si("gcs_failsafe_timeout_s"):
            self._failsafe_active = False
            return
        if not self._failsafe_active and self.mode.behaviour is not action \
                and self.mode.behaviour is not Behaviour.LAND:
            self._failsafe_active = True
            self.events.statustext(SEVERITY_CRITICAL, "Failsafe: GCS link lost")
            self.set_mode(self._behaviour_mode(action), commanded=False)

    def _run_takeoff(self) -> None:
        if abs(self.pos[2] - self._takeoff_down_m) > TAKEOFF_DONE_M:
            return
        self._takeoff_down_m = None
        self.landed_state = LANDED_STATE_IN_AIR
        self._hold_here()
        if self.mode.behaviour is Behaviour.TAKEOFF:
            self.set_mode(self._behaviour_mode(Behaviour.HOLD), commanded=False)
        elif self.mode.behaviour is Behaviour.AUTO:
            self._item_done()

    def _descend(self) -> None:
        """Land where we are: fast descent high up, the land speed near the ground."""
        f, i = self.fleet, self.row
        slow = self.height_m < LAND_SLOW_BELOW_M
        f.track_z[i] = False
        f.vel_ff[i] = (0.0, 0.0, self.params.si("land_speed_mps") if slow else self.params.si("speed_down_mps"))

    def _run_land(self) -> None:
        if self._phase == "descend":
            self._descend()
            if self.flying:
                self.landed_state = LANDED_STATE_LANDING

    def _run_rtl(self) -> None:
        home = self.home_ned
        rtl_down = home[2] - self.params.si("rtl_alt_m")
        if self._phase == "climb":
            target = self.pos.copy()
            target[2] = min(self.pos[2], rtl_down)
            self._hold_at(target)
            if self.pos[2] <= target[2] + TAKEOFF_DONE_M or not self.flying:
                self._phase = "return"
        if self._phase == "return":
            target = home.copy()
            target[2] = self.fleet.target[self.row][2]
            self._hold_at(target)
            if math.hypot(*(self.pos[:2] - home[:2])) < max(self.params.si("wp_radius_m"), 0.5):
                self._phase = "land"
        if self._phase == "land":
            self._hold_at(np.array([home[0], home[1], self.pos[2]]), track_z=False)
            self._descend()
            if self.flying:
                self.landed_state = LANDED_STATE_LANDING

    def _update_landed(self) -> None:
        f, i = self.fleet, self.row
        on_ground = self.height_m < AIRBORNE_ABOVE_M and f.vel[i][2] >= -0.05
        if not self.armed:
            self.landed_state = LANDED_STATE_ON_GROUND if self.height_m < 0.05 else self.landed_state
            return
        if self.landed_state in (LANDED_STATE_IN_AIR, LANDED_STATE_LANDING) and on_ground \
                and f.vel_ff[i][2] >= 0.0 and (not f.track_z[i] or f.target[i][2] >= self.pos[2] - 0.05):
            if self._touchdown_since_s is None:
                self._touchdown_since_s = self.time_s
            elif self.time_s - self._touchdown_since_s >= TOUCHDOWN_CONFIRM_S:
                self._touchdown()
        else:
            self._touchdown_since_s = None
        if self.landed_state == LANDED_STATE_ON_GROUND:
            if self.height_m > AIRBORNE_ABOVE_M:
                self.landed_state = LANDED_STATE_IN_AIR  # lifted off without a takeoff (OFFBOARD)
                self._ground_since_s = None
            elif self._takeoff_down_m is not None:
                self._ground_since_s = None
            elif self._ground_since_s is None:
                self._ground_since_s = self.time_s
            elif self.time_s - self._ground_since_s >= self.params.si("disarm_delay_s"):
                self.events.statustext(SEVERITY_INFO, "Disarming: landed and idle")
                self._disarm()

    def _touchdown(self) -> None:
        self._touchdown_since_s = None
        self.landed_state = LANDED_STATE_ON_GROUND
        self._ground_since_s = self.time_s
        self._hold_here()
        land_disarm = self.params.si("land_disarm_s", 0.0)
        if self.mode.behaviour in (Behaviour.LAND, Behaviour.RTL) or (
                self.mode.behaviour is Behaviour.AUTO and self._phase == "land"):
            if self.mode.behaviour is Behaviour.AUTO:
                self._item_done()
            self.events.statustext(SEVERITY_INFO, "Landed")
            if land_disarm <= 0.0:
                self._disarm()
            else:
                self._ground_since_s = self.time_s - self.params.si("disarm_delay_s") + land_disarm

    def _update_yaw(self, dt: float) -> None:
        if dt <= 0.0:
            return
        if self._yaw_target is not None:
            err = _wrap_pi(self._yaw_target - self.yaw_rad)
            rate = max(-MAX_YAW_RATE_RADPS, min(MAX_YAW_RATE_RADPS, 2.0 * err))
        elif self._yaw_rate_cmd is not None:
            rate = max(-MAX_YAW_RATE_RADPS, min(MAX_YAW_RATE_RADPS, self._yaw_rate_cmd))
        elif self.flavour.yaw_follows_course and self.flying and math.hypot(self.vel[0], self.vel[1]) > 1.0:
            err = _wrap_pi(math.atan2(self.vel[1], self.vel[0]) - self.yaw_rad)
            rate = max(-MAX_YAW_RATE_RADPS, min(MAX_YAW_RATE_RADPS, 2.0 * err))
        else:
            rate = 0.0
        if not self.flying:
            rate = 0.0
        self.yaw_rate_radps = rate
        self.yaw_rad = _wrap_pi(self.yaw_rad + rate * dt)

    # ------------------------------------------------------------------ missions
    def _mission_items(self) -> tuple[mi.MissionItem, ...]:
        return self.missions.items(0)

    def _item_target(self, item: mi.MissionItem) -> np.ndarray:
        """Fleet-frame NED target of a navigation item (lat/lon 0 means here)."""
        target = self.pos.copy()
        if item.is_global and not (item.x == 0 and item.y == 0):
            target[:2] = self.fleet.to_ned(item.lat_deg, item.lon_deg, 0.0)[:2]
        if item.is_global:
            if item.frame in mi.RELATIVE_FRAMES:
                target[2] = self.home_ned[2] - item.z
            else:
                target[2] = self._down_of_amsl(item.z)
            if item.z == 0.0 and item.command in (mi.NAV_WAYPOINT, mi.NAV_LOITER_TIME):
                target[2] = self.pos[2]  # ArduPilot: altitude 0 keeps the current altitude
        return target

    def _item_done(self) -> None:
        self.events.mission_item_reached(self.mission_seq)
        self._advance()

    def _advance(self) -> None:
        items = self._mission_items()
        self._item_started = False
        self._item_wait_until_s = None
        self._phase = ""
        if self.mission_seq + 1 >= len(items):
            self.mission_state = MISSION_STATE_COMPLETE
            self.events.statustext(SEVERITY_INFO, "Mission complete")
            if self.flying:
                self._hold_here()
        else:
            self.mission_seq += 1
        self.events.mission_current_changed()

    def _run_mission(self) -> None:
        items = self._mission_items()
        if self.mission_state == MISSION_STATE_COMPLETE or self.mission_seq >= len(items):
            return
        if self.flavour.needs_takeoff_command and not self.auto_armed:
            return  # ArduCopter on the ground in AUTO waits for MISSION_START
        for _ in range(len(items)):  # run do-commands until a navigation item holds us
            item = items[self.mission_seq]
            if item.command in mi.NAV_COMMANDS:
                self._run_nav_item(item)
                return
            self._run_do_item(item)
            if self.mission_state == MISSION_STATE_COMPLETE:
                return

    def _run_do_item(self, item: mi.MissionItem) -> None:
        if item.command == mi.DO_CHANGE_SPEED:
            self.change_speed(item.param1 if item.param1 in (0, 1) else 1, item.param2)
        elif item.command == mi.DO_JUMP:
            target, repeat = int(item.param1), int(item.param2)
            done = self._jump_counts.get(item.seq, 0)
            if 0 <= target < len(self._mission_items()) and (repeat < 0 or done < repeat):
                self._jump_counts[item.seq] = done + 1
                self.mission_seq = target
                self._item_started = False
                self.events.mission_current_changed()
                return
        elif item.command == mi.DO_SET_HOME:
            if item.param1 == 1:
                self.set_home_here()
            else:
                self.set_home(item.lat_deg, item.lon_deg, item.z)
        self._advance()

    def _run_nav_item(self, item: mi.MissionItem) -> None:
        f, i = self.fleet, self.row
        if not self._item_started:
            self._item_started = True
            self._phase = ""
            self._item_wait_until_s = None
            if item.command == mi.NAV_TAKEOFF:
                target = self.pos.copy()
                target[2] = self._item_target(item)[2]
                if target[2] >= self.pos[2] - TAKEOFF_DONE_M:
                    self._item_done()  # already above it
                    return
                self._takeoff_down_m = float(target[2])
                self.landed_state = LANDED_STATE_TAKEOFF
                self._hold_at(target)
                return
            if not self.flying and self.flavour.mission_implicit_takeoff:
                target = self.pos.copy()
                alt_target = self._item_target(item)[2]
                target[2] = min(alt_target, self.home_ned[2] - self.params.si("takeoff_alt_m"))
                self._takeoff_down_m = float(target[2])
                self._item_started = False
                self.landed_state = LANDED_STATE_TAKEOFF
                self._hold_at(target)
                return
            if item.command == mi.NAV_RETURN_TO_LAUNCH:
                self._phase = "climb"
            elif item.command == mi.NAV_LAND:
                self._phase = "land-approach"
            self._apply_limits()
            if item.command != mi.NAV_RETURN_TO_LAUNCH:
                self._hold_at(self._item_target(item))
        if item.command == mi.NAV_RETURN_TO_LAUNCH:
            self._run_rtl()  # the same climb, return and land as RTL mode
            return
        if item.command == mi.NAV_LAND:
            if self._phase == "land-approach":
                target = f.target[i]
                if math.hypot(*(self.pos[:2] - target[:2])) < 0.5:
                    self._phase = "land"
            if self._phase == "land":
                self._descend()
                if self.flying:
                    self.landed_state = LANDED_STATE_LANDING
            return
        if self._item_wait_until_s is not None:
            if self.time_s >= self._item_wait_until_s:
                self._advance()
            return
        if item.command == mi.NAV_LOITER_UNLIM:
            return
        radius = self.params.si("wp_radius_m")
        if self.flavour.wp_radius_from_item and item.command == mi.NAV_WAYPOINT and item.param2 > 0.0:
            radius = item.param2
        if float(np.linalg.norm(self.pos - f.target[i])) <= max(radius, 0.3):
            self.events.mission_item_reached(self.mission_seq)
            hold_s = item.param1 if item.command in (mi.NAV_WAYPOINT, mi.NAV_LOITER_TIME) else 0.0
            hold_s = hold_s if math.isfinite(hold_s) and hold_s > 0.0 else 0.0
            if hold_s > 0.0:
                self._item_wait_until_s = self.time_s + hold_s
            else:
                self._advance()
