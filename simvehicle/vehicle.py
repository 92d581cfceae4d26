"""One simulated vehicle as a MAVLink 2 system: intake, dispatch, answers and streams.

:class:`SimVehicle` takes datagrams (:meth:`handle_datagram`), answers every recent client
through the ``transmit(bytes, address)`` it is given, and is advanced by the server
(:meth:`control` and :meth:`publish` per simulation step, :meth:`wall_tick` per loop turn).
One table maps a message type to its handler; a handler that fails is counted and logged,
never fatal, and so is any datagram that does not parse.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from simvehicle import ftp
from simvehicle import mission as mi
from simvehicle import telemetry
from simvehicle.adsb import TrackTable
from simvehicle.autopilots.base import (
    RESULT_ACCEPTED, RESULT_DENIED, RESULT_FAILED, RESULT_UNSUPPORTED, Behaviour,
)
from simvehicle.clients import Address, Client, ClientTable
from simvehicle.config import VehicleConfig
from simvehicle.fleet import Fleet
from simvehicle.flight import FORCE_MAGIC, FlightController
from simvehicle.mission_protocol import MissionProtocol
from simvehicle.params import ParamStore, decode_value, encode_value
from simvehicle.setpoints import decode_global_setpoint, decode_local_setpoint
from agent.vehicle.link import ClockedMAVLink, VerifyingMAVLink, signing_timestamp
from simvehicle.streams import ADSB_DEFAULT_HZ, STREAMABLE, StreamSchedule

M = mavlink2
log = logging.getLogger(__name__)
COMPONENT = 1             # MAV_COMP_ID_AUTOPILOT1
MAV_TYPE_GCS = 6
INT32_MAX = 2**31 - 1
HEARTBEAT_PERIOD_S = 1.0


@dataclass
class Counters:
    """What the intake saw; exposed for tests and logs."""

    datagrams: int = 0
    messages: int = 0
    bad_data: int = 0
    bad_signature: int = 0
    not_for_us: int = 0
    clients_refused: int = 0  # datagrams from a new address while the client table was full
    handler_errors: int = 0
    step_errors: int = 0
    by_type: dict[str, int] = field(default_factory=dict)


class _Fanout:
    """File object for the pymavlink encoder: every packed frame goes to every client."""

    def __init__(self, vehicle: "SimVehicle") -> None:
        self._vehicle = vehicle

    def write(self, buf: bytes) -> None:
        self._vehicle.broadcast(bytes(buf))


class SimVehicle:
    def __init__(self, config: VehicleConfig, fleet: Fleet, transmit: Callable[[bytes, Address], None],
                 wall_clock: Callable[[], float] = time.monotonic) -> None:
        self.config = config
        self.instance = config.instance
        self.sysid = config.sysid
        self.flavour = config.flavour
        self.fleet = fleet
        self.row = fleet.add(*config.home)
        self._transmit = transmit
        self._wall = wall_clock
        sysid_name = next(s.name for s in self.flavour.params if s.role == "sysid")
        self.params = ParamStore(self.flavour.params, {sysid_name: config.sysid})
        self.mav = ClockedMAVLink(_Fanout(self), srcSystem=config.sysid, srcComponent=COMPONENT)
        self._parser_signing = None
        if config.signing_key is not None:
            self.mav.signing.secret_key = config.signing_key
            self.mav.signing.sign_outgoing = True
            self.mav.signing.timestamp = signing_timestamp()
            self._parser_signing = M.MAVLinkSigning()
            self._parser_signing.secret_key = config.signing_key
            # Streams that begin more than a minute before now are refused as replays.
            self._parser_signing.timestamp = signing_timestamp()
        self.clients = ClientTable()
        if config.gcs is not None:
            self.clients.add(Client(config.gcs, self._new_parser(), self._wall(), permanent=True))
        self.missions = mi.MissionStore()
        self.flight = FlightController(self.flavour, self.params, fleet, self.row, self.missions, self)
        self.mission_protocol = MissionProtocol(self.mav, self.missions, self._home_item,
                                                self._mission_replaced, self._may_clear_mission)
        self.streams = StreamSchedule(self.flavour.default_rates_hz)
        self.streams.set_rate(M.MAVLINK_MSG_ID_ADSB_VEHICLE, ADSB_DEFAULT_HZ, 0.0)
        self.tracks = TrackTable()
        self.counters = Counters()
        self._next_heartbeat_s = 0.0
        self._gcs_heard_s: float | None = None
        self._exclude: Address | None = None
        self._after_ack: list[Callable[["SimVehicle"], None]] = []
        self._handlers = {
            "HEARTBEAT": self._on_heartbeat,
            "TIMESYNC": self._on_timesync,
            "REQUEST_DATA_STREAM": self._on_request_data_stream,
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "SET_MODE": self._on_set_mode,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_setpoint_local,
            "SET_POSITION_TARGET_GLOBAL_INT": self._on_setpoint_global,
            "MISSION_COUNT": self._on_mission_count,
            "MISSION_ITEM_INT": self._on_mission_item_int,
            "MISSION_ITEM": self._on_mission_item,
            "MISSION_REQUEST_LIST": self._on_mission_request_list,
            "MISSION_REQUEST_INT": self._on_mission_request_int,
            "MISSION_REQUEST": self._on_mission_request,
            "MISSION_CLEAR_ALL": self._on_mission_clear_all,
            "MISSION_SET_CURRENT": self._on_mission_set_current,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set,
            "ADSB_VEHICLE": self._on_adsb_vehicle,
            "FILE_TRANSFER_PROTOCOL": self._on_file_transfer_protocol,
        }
        self._commands = {
            M.MAV_CMD_COMPONENT_ARM_DISARM: self._cmd_arm,
            M.MAV_CMD_NAV_TAKEOFF: self._cmd_takeoff,
            M.MAV_CMD_NAV_LAND: lambda c: self.flight.land(),
            M.MAV_CMD_NAV_RETURN_TO_LAUNCH: lambda c: self.flight.return_to_launch(),
            M.MAV_CMD_DO_SET_MODE: self._cmd_set_mode,
            M.MAV_CMD_MISSION_START: lambda c: self.flight.mission_start(c.p[0], c.p[1]),
            M.MAV_CMD_DO_SET_MISSION_CURRENT: self._cmd_set_mission_current,
            M.MAV_CMD_GET_HOME_POSITION: self._cmd_get_home,
            M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_capabilities,
            M.MAV_CMD_REQUEST_MESSAGE: self._cmd_request_message,
            M.MAV_CMD_SET_MESSAGE_INTERVAL: self._cmd_set_message_interval,
            M.MAV_CMD_GET_MESSAGE_INTERVAL: self._cmd_get_message_interval,
            M.MAV_CMD_DO_CHANGE_SPEED: lambda c: self.flight.change_speed(c.p[0], c.p[1]),
            M.MAV_CMD_DO_SET_HOME: self._cmd_set_home,
            M.MAV_CMD_DO_REPOSITION: self._cmd_reposition,
        }

    # ------------------------------------------------------------------ sending
    def broadcast(self, buf: bytes) -> None:
        for address in self.clients.addresses():
            if address != self._exclude:
                self._transmit(buf, address)

    def statustext(self, severity: int, text: str) -> None:
        self.mav.statustext_send(severity, text.encode("ascii", "replace")[:50])

    def mission_item_reached(self, seq: int) -> None:
        self.mav.mission_item_reached_send(seq)

    def mission_current_changed(self) -> None:
        telemetry.mission_current(self)

    def home_changed(self) -> None:
        telemetry.home_position(self)

    def send_adsb_tracks(self) -> None:
        now = self._wall()
        for track in self.tracks.fresh(now):
            self._send_track(track, now)

    def _send_track(self, track, now: float) -> None:
        m = track.msg
        tslc = min(255, int(now - track.heard_s))
        self.mav.adsb_vehicle_send(m.ICAO_address, m.lat, m.lon, m.altitude_type, m.altitude,
                                   m.heading, m.hor_velocity, m.ver_velocity,
                                   str(m.callsign).encode("ascii", "replace")[:9],
                                   m.emitter_type, tslc, m.flags, m.squawk)

    # ------------------------------------------------------------------ clock
    def control(self, time_s: float) -> None:
        """Flight logic for the simulation step at ``time_s`` (before the physics step)."""
        now = self._wall()
        silent = None if self._gcs_heard_s is None else now - self._gcs_heard_s
        self.flight.tick(time_s, silent)

    def publish(self, time_s: float) -> None:
        """Send the heartbeat and the streamed messages that are due at ``time_s``."""
        if not self.clients:
            return
        if time_s >= self._next_heartbeat_s:
            self._next_heartbeat_s = max(self._next_heartbeat_s + HEARTBEAT_PERIOD_S, time_s)
            telemetry.heartbeat(self)
        for msgid in self.streams.due(time_s):
            telemetry.SENDERS[msgid](self)

    def wall_tick(self, now_s: float) -> None:
        """Link housekeeping on the wall clock: forget quiet clients, retry mission requests."""
        self.clients.expire(now_s)
        self.mission_protocol.tick(now_s)
        self.tracks.expire(now_s)

    # ------------------------------------------------------------------ intake
    def _new_parser(self):
        parser = VerifyingMAVLink(None, srcSystem=self.sysid, srcComponent=COMPONENT)
        parser.robust_parsing = True
        if self._parser_signing is not None:
            parser.signing = self._parser_signing  # one replay window for all peers
        return parser

    def handle_datagram(self, data: bytes, address: Address) -> None:
        """Parse one datagram from ``address`` and act on every message in it.

        Only a datagram with a valid (and, with signing, correctly signed) message makes its
        sender a client or keeps it one: noise from spoofed addresses gets no streams.
        """
        now = self._wall()
        self.counters.datagrams += 1
        client = self.clients.get(address)
        parser = client.parser if client is not None else self._new_parser()
        msgs = self._parse(parser, data)
        if any(m.get_type() != "BAD_DATA" for m in msgs):
            if client is None:
                client = self.clients.add(Client(address, parser, now))
                if client is None:
                    self.counters.clients_refused += 1
                    return
            client.last_heard_s = now
        for msg in msgs:
            self._dispatch(msg, client)

    def _parse(self, parser, data: bytes) -> list:
        try:
            msgs = parser.parse_buffer(data) or []
        except Exception:  # pymavlink raises a few non-MAVError errors on hostile input
            msgs = []
            self.counters.bad_data += 1
        if parser.buf_len():
            # A frame cut short by the datagram's end: UDP will not bring the rest.
            self.counters.bad_data += 1
            parser.buf = bytearray()
            parser.buf_index = 0
            parser.expected_length = M.HEADER_LEN_V1 + 2
        return msgs

    def _dispatch(self, msg, client: Client | None) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            if "signature" in str(getattr(msg, "reason", "")):
                self.counters.bad_signature += 1
            else:
                self.counters.bad_data += 1
            return
        self.counters.messages += 1
        target_system = getattr(msg, "target_system", 0)
        target_component = getattr(msg, "target_component", 0)
        if target_system not in (0, self.sysid) or target_component not in (0, COMPONENT):
            self.counters.not_for_us += 1
            return
        handler = self._handlers.get(mtype)
        if handler is None:
            return
        self.counters.by_type[mtype] = self.counters.by_type.get(mtype, 0) + 1
        peer = (msg.get_srcSystem(), msg.get_srcComponent())
        try:
            handler(msg, peer, client)
        except Exception:
            self.counters.handler_errors += 1
            log.exception("vehicle %d: %s handler failed", self.sysid, mtype)

    # ------------------------------------------------------------------ handlers
    def _on_heartbeat(self, msg, peer, client) -> None:
        if msg.type == MAV_TYPE_GCS:
            self._gcs_heard_s = self._wall()

    def _on_timesync(self, msg, peer, client) -> None:
        if msg.tc1 == 0:
            self.mav.timesync_send(time.monotonic_ns(), msg.ts1)

    def _on_request_data_stream(self, msg, peer, client) -> None:
        hz = float(msg.req_message_rate) if msg.start_stop else 0.0
        self.streams.set_group(int(msg.req_stream_id), hz, self.flight.time_s)

    def _on_set_mode(self, msg, peer, client) -> None:
        mode = self.flavour.mode_from_custom(msg.custom_mode)
        result = self.flavour.mode_refused_result if mode is None else self.flight.set_mode(mode)
        self.mav.command_ack_send(M.MAVLINK_MSG_ID_SET_MODE, result, 0, 0, peer[0], peer[1])

    def _on_command_long(self, msg, peer, client) -> None:
        params = (msg.param1, msg.param2, msg.param3, msg.param4, msg.param5, msg.param6, msg.param7)
        self._command(_Command(int(msg.command), params, None), peer)

    def _on_command_int(self, msg, peer, client) -> None:
        x = math.nan if msg.x == INT32_MAX else msg.x * 1e-7
        y = math.nan if msg.y == INT32_MAX else msg.y * 1e-7
        z = float(msg.z)
        if msg.frame in mi.RELATIVE_FRAMES and self.flight.home is not None and math.isfinite(z) \
                and msg.command != M.MAV_CMD_NAV_TAKEOFF:
            z += self.flight.home[2]  # to AMSL, which the commands below expect
        params = (msg.param1, msg.param2, msg.param3, msg.param4, x, y, z)
        self._command(_Command(int(msg.command), params, int(msg.frame)), peer)

    def _command(self, cmd: "_Command", peer) -> None:
        handler = self._commands.get(cmd.command)
        self._after_ack.clear()
        result = RESULT_UNSUPPORTED if handler is None else handler(cmd)
        self.mav.command_ack_send(cmd.command, result, 0, 0, peer[0], peer[1])
        # Requested messages follow the ACK, as ArduPilot queues them behind it.
        for sender in self._after_ack:
            sender(self)
        self._after_ack.clear()

    def _cmd_arm(self, c: "_Command") -> int:
        force = int(c.p[1]) == FORCE_MAGIC if math.isfinite(c.p[1]) else False
        if c.p[0] == 1.0:
            return self.flight.arm(force)
        if c.p[0] == 0.0:
            return self.flight.disarm(force)
        return RESULT_DENIED

    def _cmd_takeoff(self, c: "_Command") -> int:
        alt = c.p[6]
        if c.frame is not None and self.flavour.takeoff_alt_amsl and c.frame in mi.RELATIVE_FRAMES \
                and math.isfinite(alt) and self.flight.home is not None:
            alt += self.flight.home[2]
        elif c.frame is not None and not self.flavour.takeoff_alt_amsl and c.frame not in mi.RELATIVE_FRAMES \
                and math.isfinite(alt) and self.flight.home is not None:
            alt -= self.flight.home[2]
        return self.flight.takeoff(alt)

    def _cmd_set_mode(self, c: "_Command") -> int:
        if not (math.isfinite(c.p[0]) and int(c.p[0]) & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
            return RESULT_UNSUPPORTED  # only custom modes are meaningful to both firmwares
        mode = self.flavour.mode_from_command(c.p[1], c.p[2])
        if mode is None:
            return self.flavour.mode_refused_result
        return self.flight.set_mode(mode)

    def _cmd_set_mission_current(self, c: "_Command") -> int:
        ok = math.isfinite(c.p[0]) and self.flight.set_mission_current(int(c.p[0]))
        return RESULT_ACCEPTED if ok else RESULT_DENIED

    def _cmd_get_home(self, c: "_Command") -> int:
        if self.flight.home is None:
            return RESULT_FAILED
        self._after_ack.append(telemetry.home_position)
        return RESULT_ACCEPTED

    def _cmd_capabilities(self, c: "_Command") -> int:
        self._after_ack.append(telemetry.autopilot_version)
        return RESULT_ACCEPTED

    def _cmd_request_message(self, c: "_Command") -> int:
        msgid = int(c.p[0]) if math.isfinite(c.p[0]) else -1
        if msgid == M.MAVLINK_MSG_ID_HOME_POSITION and self.flight.home is None:
            return RESULT_FAILED
        sender = telemetry.SENDERS.get(msgid)
        if sender is None:
            return RESULT_DENIED
        self._after_ack.append(sender)
        return RESULT_ACCEPTED

    def _cmd_set_message_interval(self, c: "_Command") -> int:
        msgid = int(c.p[0]) if math.isfinite(c.p[0]) else -1
        if msgid not in STREAMABLE or not math.isfinite(c.p[1]):
            return RESULT_DENIED
        if msgid == M.MAVLINK_MSG_ID_HEARTBEAT:
            return RESULT_ACCEPTED  # the heartbeat stays at 1 Hz
        self.streams.set_interval_us(msgid, c.p[1], self.flight.time_s)
        return RESULT_ACCEPTED

    def _cmd_get_message_interval(self, c: "_Command") -> int:
        msgid = int(c.p[0]) if math.isfinite(c.p[0]) else -1
        if msgid not in STREAMABLE:
            return RESULT_DENIED
        interval = 1_000_000 if msgid == M.MAVLINK_MSG_ID_HEARTBEAT else self.streams.interval_us(msgid)
        self._after_ack.append(lambda v: v.mav.message_interval_send(msgid, interval))
        return RESULT_ACCEPTED

    def _cmd_set_home(self, c: "_Command") -> int:
        if c.p[0] == 1.0:
            if not self.flight.gps_fix:
                return RESULT_FAILED
            self.flight.set_home_here()
            return RESULT_ACCEPTED
        return self.flight.set_home(c.p[4], c.p[5], c.p[6])

    def _cmd_reposition(self, c: "_Command") -> int:
        change_mode = math.isfinite(c.p[1]) and int(c.p[1]) & 1 == 1
        return self.flight.reposition(c.p[4], c.p[5], c.p[6], change_mode)

    # ------------------------------------------------------------------ setpoints
    def _on_setpoint_local(self, msg, peer, client) -> None:
        sp = decode_local_setpoint(msg, self.flight, self.flavour.setpoint_per_axis)
        if sp is not None:
            self.flight.setpoint(sp)

    def _on_setpoint_global(self, msg, peer, client) -> None:
        sp = decode_global_setpoint(msg, self.flight, self.flavour.setpoint_per_axis)
        if sp is not None:
            self.flight.setpoint(sp)

    # ------------------------------------------------------------------ missions
    def _home_item(self) -> mi.MissionItem | None:
        if not self.flavour.mission_home_at_zero:
            return None
        lat, lon, alt = self.flight.home or self.config.home
        return mi.MissionItem(0, 0, mi.NAV_WAYPOINT, 0, 1, 0.0, 0.0, 0.0, 0.0,
                              int(round(lat * 1e7)), int(round(lon * 1e7)), float(alt))

    def _mission_replaced(self, mission_type: int) -> None:
        if mission_type == M.MAV_MISSION_TYPE_MISSION:
            self.flight.mission_replaced()

    def _may_clear_mission(self) -> bool:
        return not (self.flight.mode.behaviour is Behaviour.AUTO and self.flight.armed)

    def _on_mission_count(self, msg, peer, client) -> None:
        self.mission_protocol.on_count(msg, peer, self._wall())

    def _on_mission_item_int(self, msg, peer, client) -> None:
        self.mission_protocol.on_item(mi.item_from_int(msg), peer, self._wall())

    def _on_mission_item(self, msg, peer, client) -> None:
        self.mission_protocol.on_item(mi.item_from_float(msg), peer, self._wall())

    def _on_mission_request_list(self, msg, peer, client) -> None:
        self.mission_protocol.on_request_list(msg, peer)

    def _on_mission_request_int(self, msg, peer, client) -> None:
        self.mission_protocol.on_request(msg, peer, as_int=True)

    def _on_mission_request(self, msg, peer, client) -> None:
        self.mission_protocol.on_request(msg, peer, as_int=False)

    def _on_mission_clear_all(self, msg, peer, client) -> None:
        self.mission_protocol.on_clear_all(msg, peer)

    def _on_mission_set_current(self, msg, peer, client) -> None:
        if self.flight.set_mission_current(int(msg.seq)):
            return
        telemetry.mission_current(self)  # refused: tell the sender where we really are

    # ------------------------------------------------------------------ parameters
    def _send_param(self, index: int) -> None:
        spec = self.params.spec(index)
        wire = encode_value(self.params.value(index), spec.ptype, self.flavour.param_bytewise)
        self.mav.param_value_send(spec.name.encode("ascii"), wire, spec.ptype, len(self.params), index)

    def _on_param_request_list(self, msg, peer, client) -> None:
        for index in range(len(self.params)):
            self._send_param(index)

    def _on_param_request_read(self, msg, peer, client) -> None:
        if msg.param_index >= 0:
            index = msg.param_index if msg.param_index < len(self.params) else None
        else:
            index = self.params.index_of(_param_name(msg.param_id))
        if index is not None:
            self._send_param(index)

    def _on_param_set(self, msg, peer, client) -> None:
        name = _param_name(msg.param_id)
        index = self.params.index_of(name)
        if index is None:
            return  # unknown names go unanswered, as on the real firmware
        spec = self.params.spec(index)
        value = decode_value(float(msg.param_value), spec.ptype, self.flavour.param_bytewise)
        if self.params.set(name, value) is None:
            return
        self._send_param(index)
        self.flight.params_changed()

    def _on_file_transfer_protocol(self, msg, peer, client) -> None:
        self.mav.file_transfer_protocol_send(0, peer[0], peer[1], ftp.refusal(msg.payload))

    # ------------------------------------------------------------------ ADS-B
    def _on_adsb_vehicle(self, msg, peer, client) -> None:
        now = self._wall()
        track = self.tracks.update(msg, now, client.address)
        if track is None:
            return
        # A receiver passes what it hears to everybody else at once; the stream repeats it.
        self._exclude = client.address
        try:
            self._send_track(track, now)
        finally:
            self._exclude = None


@dataclass(frozen=True)
class _Command:
    command: int
    p: tuple[float, ...]
    frame: int | None


def _param_name(raw) -> str:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    return str(raw).split("\x00", 1)[0]
