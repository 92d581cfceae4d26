"""Which telemetry a vehicle streams and when: message intervals and ArduPilot stream groups.

Rates live per vehicle (a UDP port is one MAVLink channel). Times are simulated seconds, as
in ArduPilot SITL: at ``--speedup F`` a 10 Hz stream arrives 10 F times per wall second, so a
client running F times faster sees the rates it asked for.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

M = mavlink2
# Messages this simulator can produce on a schedule.
STREAMABLE = frozenset({
    M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_GPS_RAW_INT, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
    M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_ATTITUDE, M.MAVLINK_MSG_ID_VFR_HUD,
    M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, M.MAVLINK_MSG_ID_HOME_POSITION,
    M.MAVLINK_MSG_ID_BATTERY_STATUS, M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED,
    M.MAVLINK_MSG_ID_MISSION_CURRENT, M.MAVLINK_MSG_ID_SYSTEM_TIME, M.MAVLINK_MSG_ID_ADSB_VEHICLE,
    M.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN, M.MAVLINK_MSG_ID_ATTITUDE_QUATERNION,
    M.MAVLINK_MSG_ID_AUTOPILOT_VERSION, M.MAVLINK_MSG_ID_HEARTBEAT, M.MAVLINK_MSG_ID_EKF_STATUS_REPORT,
    M.MAVLINK_MSG_ID_ESTIMATOR_STATUS,  # PX4's estimator report (ArduPilot's is EKF_STATUS_REPORT)
})

# REQUEST_DATA_STREAM groups as ArduCopter's GCS_MAVLINK_Copter fills them.
DATA_STREAM_GROUPS: dict[int, tuple[int, ...]] = {
    M.MAV_DATA_STREAM_EXTENDED_STATUS: (M.MAVLINK_MSG_ID_SYS_STATUS, M.MAVLINK_MSG_ID_GPS_RAW_INT,
                                        M.MAVLINK_MSG_ID_MISSION_CURRENT,
                                        M.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED),
    M.MAV_DATA_STREAM_POSITION: (M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, M.MAVLINK_MSG_ID_LOCAL_POSITION_NED),
    M.MAV_DATA_STREAM_EXTRA1: (M.MAVLINK_MSG_ID_ATTITUDE,),
    M.MAV_DATA_STREAM_EXTRA2: (M.MAVLINK_MSG_ID_VFR_HUD,),
    M.MAV_DATA_STREAM_EXTRA3: (M.MAVLINK_MSG_ID_SYSTEM_TIME, M.MAVLINK_MSG_ID_BATTERY_STATUS,
                               M.MAVLINK_MSG_ID_EXTENDED_SYS_STATE, M.MAVLINK_MSG_ID_EKF_STATUS_REPORT),
}
ADSB_DEFAULT_HZ = 1.0
MAX_RATE_HZ = 25.0  # one message per simulation step at most


class StreamSchedule:
    """msgid -> (interval, next due time); :meth:`due` yields what to send now."""

    def __init__(self, default_rates_hz: dict[int, float]) -> None:
        self._default = dict(default_rates_hz)
        self._interval: dict[int, float] = {}
        self._next: dict[int, float] = {}
        for msgid, hz in default_rates_hz.items():
            self.set_rate(msgid, hz, 0.0)

    def set_rate(self, msgid: int, hz: float, now_s: float) -> None:
        """Stream ``msgid`` at ``hz`` (<= 0 stops it)."""
        if hz <= 0.0:
            self._interval.pop(msgid, None)
            self._next.pop(msgid, None)
            return
        interval = 1.0 / min(hz, MAX_RATE_HZ)
        self._interval[msgid] = interval
        self._next[msgid] = min(self._next.get(msgid, now_s), now_s + interval)

    def set_interval_us(self, msgid: int, interval_us: float, now_s: float) -> None:
        """MAV_CMD_SET_MESSAGE_INTERVAL semantics: -1 stops, 0 restores the default rate."""
        if interval_us < 0:
            self.set_rate(msgid, 0.0, now_s)
        elif interval_us == 0:
            self.set_rate(msgid, self._default.get(msgid, 0.0), now_s)
        else:
            self.set_rate(msgid, 1e6 / interval_us, now_s)

    def interval_us(self, msgid: int) -> int:
        """MESSAGE_INTERVAL's value: -1 when not streamed."""
        interval = self._interval.get(msgid)
        return -1 if interval is None else int(round(interval * 1e6))

    def set_group(self, stream_id: int, hz: float, now_s: float) -> None:
        """REQUEST_DATA_STREAM: every message of a group (or all groups) at one rate."""
        groups = DATA_STREAM_GROUPS.values() if stream_id == M.MAV_DATA_STREAM_ALL \
            else (DATA_STREAM_GROUPS.get(stream_id, ()),)
        for group in groups:
            for msgid in group:
                self.set_rate(msgid, hz, now_s)

    def due(self, now_s: float) -> list[int]:
        """Messages due at ``now_s``; each is rescheduled one interval on (without bursts
        after a stall)."""
        out = []
        for msgid, when in self._next.items():
            if when <= now_s:
                out.append(msgid)
                interval = self._interval[msgid]
                nxt = when + interval
                self._next[msgid] = nxt if nxt > now_s else now_s + interval
        return out
