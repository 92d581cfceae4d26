"""Firmware conventions, one module per autopilot family, chosen from the HEARTBEAT.

Everything that differs between ArduPilot and PX4 lives behind :class:`Autopilot`: flight
mode numbers, which mode takes velocity setpoints and how to enter it, which setpoint
type_masks the firmware honours, takeoff altitude datum, parameter names and encoding, and
which streams to ask for. The :class:`agent.vehicle.vehicle.Vehicle` stays firmware-neutral.
"""

from __future__ import annotations

from dataclasses import dataclass

from agent.vehicle.errors import UnknownMode, UnsupportedAutopilot

MAV_AUTOPILOT_ARDUPILOTMEGA = 3
MAV_AUTOPILOT_PX4 = 12
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1

# SET_POSITION_TARGET type_mask bits ("ignore" flags)
IGNORE_X, IGNORE_Y, IGNORE_Z = 1, 2, 4
IGNORE_VX, IGNORE_VY, IGNORE_VZ = 8, 16, 32
IGNORE_AX, IGNORE_AY, IGNORE_AZ = 64, 128, 256
IGNORE_YAW, IGNORE_YAW_RATE = 1024, 2048
IGNORE_POSITION = IGNORE_X | IGNORE_Y | IGNORE_Z
IGNORE_ACCEL = IGNORE_AX | IGNORE_AY | IGNORE_AZ


@dataclass(frozen=True)
class StreamRequest:
    """One message the agent needs, at a rate in vehicle (simulated) time."""

    msg_id: int
    rate_hz: float
    essential: bool = True


MSG_LOCAL_POSITION_NED = 32
MSG_EKF_STATUS_REPORT = 193
MSG_ESTIMATOR_STATUS = 230

# What the agent reads; rates in vehicle time (a --speedup F vehicle sends F times as often).
# Each family is asked for its share only (Autopilot.streams): every message parsed costs the
# agent CPU, and a co-hosted process parses those of all its UAVs.
STREAMS: tuple[StreamRequest, ...] = (
    StreamRequest(33, 20.0),  # GLOBAL_POSITION_INT: the swarm frame comes from it
    StreamRequest(MSG_LOCAL_POSITION_NED, 10.0),  # only to turn an AMSL altitude into local z
    StreamRequest(1, 2.0),  # SYS_STATUS: pre-arm health
    StreamRequest(245, 2.0),  # EXTENDED_SYS_STATE: landed state
    StreamRequest(242, 0.5, essential=False),  # HOME_POSITION
    StreamRequest(246, 5.0, essential=False),  # ADSB_VEHICLE: ArduPilot's SRx_ADSB may be low
    # shown by `groundstation status` before an origin: fix and estimator (one family each)
    StreamRequest(24, 1.0, essential=False),  # GPS_RAW_INT
    StreamRequest(MSG_EKF_STATUS_REPORT, 1.0, essential=False),  # ArduPilot's
    StreamRequest(MSG_ESTIMATOR_STATUS, 1.0, essential=False),  # PX4's
)
# REQUEST_DATA_STREAM fallback for firmware without SET_MESSAGE_INTERVAL: (stream id, Hz)
DATA_STREAMS: tuple[tuple[int, float], ...] = ((6, 20.0), (2, 2.0), (10, 4.0), (12, 2.0))


class Autopilot:
    """Conventions of one autopilot family. Subclasses fill the class attributes."""

    name: str = ""
    mav_autopilot: int = 0
    velocity_mode: str = ""  # the mode that follows SET_POSITION_TARGET_LOCAL_NED velocities
    velocity_prestream_s: float = 0.0  # setpoints must stream this long before velocity_mode
    takeoff_mode: str | None = None  # mode to be in before arming for a takeoff
    hold_modes: tuple[str, ...] = ()  # tried in order
    land_mode: str = ""
    rtl_mode: str = ""
    # concept -> candidate names, newest first; the vehicle's own list decides which exists
    param_names: dict[str, tuple[str, ...]] = {}
    param_bytewise: bool = False  # default PARAM_VALUE encoding when AUTOPILOT_VERSION is silent
    altitude_with_velocity: bool = False  # honours z position together with x/y velocity
    estimator_msg_id: int = 0  # the estimator report this family sends
    _velocity_mask_base: int = 0  # type_mask of a velocity-only setpoint

    def __init__(self) -> None:
        self._by_name = self._modes()
        self._by_number = {number: name for name, number in self._by_name.items()}

    # -- modes -----------------------------------------------------------------------------

    def _modes(self) -> dict[str, int]:
        """Mode name -> custom_mode, as the HEARTBEAT carries it."""
        raise NotImplementedError

    @property
    def mode_names(self) -> tuple[str, ...]:
        return tuple(self._by_name)

    def custom_mode(self, name: str) -> int:
        try:
            return self._by_name[name.upper()]
        except (KeyError, AttributeError):
            raise UnknownMode(
                f"{self.name} has no mode {name!r}; known: {', '.join(self._by_name)}"
            ) from None

    def mode_name(self, custom_mode: int) -> str:
        return self._by_number.get(custom_mode, f"{self.name.upper()}_MODE_{custom_mode}")

    def do_set_mode_params(self, name: str) -> tuple[float, float, float]:
        """MAV_CMD_DO_SET_MODE params 1-3 that select ``name``."""
        return (float(MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(self.custom_mode(name)), 0.0)

    def pre_arm_mode(self, current_mode: str) -> str | None:
        """A mode to switch to before arming from ``current_mode``, if arming there fails."""
        return None

    def streams(self) -> tuple[StreamRequest, ...]:
        """The STREAMS this family's conventions read: LOCAL_POSITION_NED only where a setpoint
        carries a local z (altitude_with_velocity), and its own estimator report."""
        skip = {MSG_EKF_STATUS_REPORT, MSG_ESTIMATOR_STATUS} - {self.estimator_msg_id}
        if not self.altitude_with_velocity:
            skip.add(MSG_LOCAL_POSITION_NED)
        return tuple(s for s in STREAMS if s.msg_id not in skip)

    # -- setpoints -------------------------------------------------------------------------

    def velocity_type_mask(self, *, with_accel: bool, with_altitude: bool) -> int:
        """type_mask for a LOCAL_NED velocity setpoint (yaw held)."""
        mask = self._velocity_mask_base
        if with_accel:
            mask &= ~IGNORE_ACCEL
        if with_altitude and self.altitude_with_velocity:
            mask &= ~IGNORE_Z
        return mask

    # -- takeoff ---------------------------------------------------------------------------

    def takeoff_param7(self, relative_alt_m: float, home_alt_amsl_m: float | None) -> float:
        """MAV_CMD_NAV_TAKEOFF param 7 for a climb to ``relative_alt_m`` above home."""
        raise NotImplementedError

    # -- parameters ------------------------------------------------------------------------

    def param_candidates(self, name: str) -> tuple[str, ...]:
        """Names to try for ``name`` (a concept like "sysid" or any known spelling)."""
        if name in self.param_names:
            return self.param_names[name]
        upper = name.upper()
        for names in self.param_names.values():
            if upper in names:
                return names
        return (upper,)


def autopilot_for(mav_autopilot: int) -> Autopilot:
    """The conventions of the autopilot a HEARTBEAT names."""
    from agent.vehicle.autopilots.ardupilot import ArduPilot
    from agent.vehicle.autopilots.px4 import PX4

    for cls in (ArduPilot, PX4):
        if cls.mav_autopilot == mav_autopilot:
            return cls()
    raise UnsupportedAutopilot(
        f"HEARTBEAT names MAV_AUTOPILOT {mav_autopilot}; supported are ArduPilot "
        f"({MAV_AUTOPILOT_ARDUPILOTMEGA}) and PX4 ({MAV_AUTOPILOT_PX4})"
    )
