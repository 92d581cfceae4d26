"""Hostile datagrams: random bytes and mutated valid frames never crash a vehicle, are
counted, and the vehicle keeps answering (in-process with hypothesis, and a real process)."""

from __future__ import annotations

import dataclasses
import random
import socket
import time

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from simvehicle.cli import build_parser, configs_from_args
from simvehicle.clients import MAX_CLIENTS
from simvehicle.fleet import Fleet
from simvehicle.vehicle import SimVehicle
from tests.simvehicle.helpers import MavClient, SimProcess

M = mavlink2
PEER = ("127.0.0.1", 40000)
pytestmark = pytest.mark.timeout(120)


class _Buffer:
    def write(self, buf: bytes) -> None:
        pass


def _valid_frames(signing_key: bytes | None = None, timestamp: int = 0) -> list[bytes]:
    """One packed frame of each message type the vehicle handles, with plausible values,
    signed from ``timestamp`` (10 us units since 2015) when a key is given."""
    mav = M.MAVLink(_Buffer(), srcSystem=255, srcComponent=190)
    if signing_key is not None:
        mav.signing.secret_key = signing_key
        mav.signing.sign_outgoing = True
        mav.signing.timestamp = timestamp
    msgs = [
        M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3),
        M.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0),
        M.MAVLink_command_long_message(1, 1, 22, 0, 0, 0, 0, 0, 0, 0, 10),
        M.MAVLink_command_long_message(1, 1, 511, 0, 33, 100000, 0, 0, 0, 0, 0),
        M.MAVLink_command_int_message(1, 1, 6, 192, 0, 0, 1, 1, 0, 0, -353632610, 1491652300, 20),
        M.MAVLink_set_mode_message(1, 1, 4),
        M.MAVLink_set_position_target_local_ned_message(0, 1, 1, 1, 0x0DC7, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0),
        M.MAVLink_set_position_target_global_int_message(0, 1, 1, 6, 0x0DF8, -353632610, 1491652300, 10,
                                                         0, 0, 0, 0, 0, 0, 0, 0),
        M.MAVLink_mission_count_message(1, 1, 3, 0),
        M.MAVLink_mission_item_int_message(1, 1, 0, 6, 16, 0, 1, 0, 0, 0, 0, -353632610, 1491652300, 10, 0),
        M.MAVLink_mission_item_message(1, 1, 1, 3, 16, 0, 1, 0, 0, 0, 0, -35.36, 149.16, 10, 0),
        M.MAVLink_mission_request_list_message(1, 1, 0),
        M.MAVLink_mission_request_int_message(1, 1, 0, 0),
        M.MAVLink_mission_clear_all_message(1, 1, 0),
        M.MAVLink_mission_set_current_message(1, 1, 1),
        M.MAVLink_param_request_list_message(1, 1),
        M.MAVLink_param_request_read_message(1, 1, b"WPNAV_SPEED", -1),
        M.MAVLink_param_set_message(1, 1, b"WPNAV_SPEED", 700.0, 9),
        M.MAVLink_request_data_stream_message(1, 1, 0, 10, 1),
        M.MAVLink_adsb_vehicle_message(7, -353632610, 1491652300, 1, 600000, 0, 100, 0, b"X", 14, 0, 3, 0),
        M.MAVLink_timesync_message(0, 12345),
    ]
    return [bytes(m.pack(mav)) for m in msgs]


FRAMES = _valid_frames()


def _vehicle(*args: str) -> tuple[SimVehicle, list[bytes]]:
    sent: list[bytes] = []
    cfg = configs_from_args(build_parser().parse_args(["--listen", "udp://127.0.0.1:0", *args]))[0]
    fleet = Fleet(cfg.home, 1, seed=0)
    vehicle = SimVehicle(cfg, fleet, lambda buf, addr: sent.append(buf))
    return vehicle, sent


def _answers(vehicle: SimVehicle, sent: list[bytes], address=("127.0.0.1", 40001)) -> bool:
    """After the abuse: does a valid REQUEST_MESSAGE from ``address`` still get its COMMAND_ACK?"""
    sent.clear()
    ping = M.MAVLink(_Buffer(), srcSystem=255, srcComponent=190)
    vehicle.handle_datagram(bytes(M.MAVLink_command_long_message(1, 1, 512, 0, 148, 0, 0, 0, 0, 0, 0).pack(ping)),
                            address)
    parser = M.MAVLink(None)
    parser.robust_parsing = True
    msgs = [m for buf in sent for m in (parser.parse_buffer(buf) or [])]
    return any(m.get_type() == "COMMAND_ACK" and m.command == 512 and m.result == 0 for m in msgs)


def _mutate(frame: bytes, rnd: random.Random) -> bytes:
    data = bytearray(frame)
    for _ in range(rnd.randint(1, 4)):
        choice = rnd.random()
        if choice < 0.5 and data:
            data[rnd.randrange(len(data))] = rnd.randrange(256)
        elif choice < 0.7 and len(data) > 1:
            del data[rnd.randrange(len(data)):]          # truncated
        elif choice < 0.85:
            data += bytes(rnd.randrange(256) for _ in range(rnd.randint(1, 20)))
        else:
            data = data + bytes(frame)                    # two frames in one datagram
    return bytes(data)


@settings(max_examples=80, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.one_of(st.binary(max_size=300),
                          st.tuples(st.sampled_from(range(len(FRAMES))), st.integers(0, 2**32 - 1))),
                min_size=1, max_size=8))
def test_random_and_mutated_datagrams_never_break_a_vehicle(datagrams):
    for autopilot in ("ardupilot", "px4"):
        vehicle, sent = _vehicle("--autopilot", autopilot)
        for d in datagrams:
            if isinstance(d, tuple):
                d = _mutate(FRAMES[d[0]], random.Random(d[1]))
            vehicle.handle_datagram(d, PEER)
            vehicle.control(vehicle.flight.time_s + 0.02)
            vehicle.fleet.step(0.02)
            vehicle.publish(vehicle.flight.time_s)
        assert vehicle.counters.handler_errors == 0
        assert vehicle.counters.datagrams == len(datagrams)
        assert _answers(vehicle, sent)


def test_every_valid_frame_is_handled_without_error():
    vehicle, sent = _vehicle()
    for frame in FRAMES:
        vehicle.handle_datagram(frame, PEER)
    assert vehicle.counters.messages == len(FRAMES)
    assert vehicle.counters.bad_data == 0 and vehicle.counters.handler_errors == 0
    assert sent, "the vehicle answered nothing"


def test_truncated_and_corrupted_frames_are_counted_as_bad_data():
    vehicle, sent = _vehicle()
    frame = FRAMES[1]
    vehicle.handle_datagram(frame[:-3], PEER)                      # cut short
    vehicle.handle_datagram(frame[:-2] + b"\x00\x00", PEER)         # wrong checksum
    vehicle.handle_datagram(b"\x00garbage", PEER)                   # not MAVLink at all
    assert vehicle.counters.bad_data == 3
    assert vehicle.counters.messages == 0
    assert len(vehicle.clients) == 0, "noise must not make its sender a client"
    assert _answers(vehicle, sent)


def test_unsigned_badly_signed_and_stale_frames_are_refused_when_signing():
    key = bytes(range(32))
    cfg = dataclasses.replace(configs_from_args(build_parser().parse_args([]))[0], signing_key=key)
    vehicle = SimVehicle(cfg, Fleet(cfg.home, 1, seed=0), lambda buf, addr: None)
    now = int((time.time() - 1420070400) * 1e5)
    refused = FRAMES + _valid_frames(b"\x02" * 32, now) + _valid_frames(key, timestamp=1)
    for frame in refused:
        vehicle.handle_datagram(frame, PEER)
    assert vehicle.counters.messages == 0
    assert vehicle.counters.bad_signature == len(refused)
    good = _valid_frames(key, now)
    vehicle.handle_datagram(good[1], PEER)
    assert vehicle.counters.messages == 1
    vehicle.handle_datagram(good[1], ("127.0.0.1", 40002))  # the same frame replayed elsewhere
    assert vehicle.counters.messages == 1 and vehicle.counters.bad_signature == len(refused) + 1
    assert vehicle.clients.addresses() == [PEER], "only the correctly signed sender is a client"


def test_valid_frames_from_many_source_ports_make_at_most_max_clients():
    vehicle, sent = _vehicle()
    vehicle.handle_datagram(FRAMES[0], PEER)
    flood = [("127.0.0.1", 41000 + k) for k in range(3 * MAX_CLIENTS)]
    for address in flood:
        vehicle.handle_datagram(FRAMES[0], address)
    assert len(vehicle.clients) == MAX_CLIENTS
    assert vehicle.counters.clients_refused == len(flood) - (MAX_CLIENTS - 1)
    assert PEER in vehicle.clients.addresses()
    assert _answers(vehicle, sent, PEER), "the client already there keeps its link"
    assert not _answers(vehicle, sent, flood[-1]), "a refused address gets no answer"
    assert vehicle.counters.clients_refused == len(flood) - (MAX_CLIENTS - 1) + 1


def test_a_real_process_survives_a_flood_of_hostile_datagrams():
    rnd = random.Random(7)
    with SimProcess("--autopilot", "px4") as sim:
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            for i in range(3000):
                if i % 2:
                    data = _mutate(FRAMES[rnd.randrange(len(FRAMES))], rnd)
                else:
                    data = bytes(rnd.randrange(256) for _ in range(rnd.randint(0, 400)))
                sock.sendto(data, ("127.0.0.1", sim.port))
        finally:
            sock.close()
        with MavClient(sim.port) as c:
            c.hello()
            ack = c.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
            assert ack.result == M.MAV_RESULT_ACCEPTED
        assert sim.alive()
    assert not any("Traceback" in line for line in sim.stderr_lines), "".join(sim.stderr_lines)[-3000:]


@settings(max_examples=20, deadline=None, derandomize=True)
@given(st.data())
def test_no_parameter_value_makes_the_simulation_diverge(data):
    for autopilot in (data.draw(st.sampled_from(("ardupilot", "px4"))),):
        vehicle, sent = _vehicle("--autopilot", autopilot, "--speedup", "1")
        mav = M.MAVLink(_Buffer(), srcSystem=255, srcComponent=190)
        names = [s.name for s in vehicle.flavour.params]
        for _ in range(3):
            name = data.draw(st.sampled_from(names))
            value = data.draw(st.floats(width=32, allow_nan=True, allow_infinity=True))
            vehicle.handle_datagram(bytes(M.MAVLink_param_set_message(1, 1, name.encode(), value, 9).pack(mav)), PEER)
        vehicle.streams.set_group(0, 10.0, 0.0)
        script = [M.MAVLink_set_mode_message(1, 1, 4 if autopilot == "ardupilot" else (4 << 16) | (3 << 24)),
                  M.MAVLink_command_long_message(1, 1, 400, 0, 1, 21196, 0, 0, 0, 0, 0),
                  M.MAVLink_command_long_message(1, 1, 22, 0, 0, 0, 0, 0, 0, 0, 20),
                  M.MAVLink_command_long_message(1, 1, 20, 0, 0, 0, 0, 0, 0, 0, 0)]
        for k in range(300):  # 6 simulated seconds: arm, take off, return
            if k % 75 == 10:
                vehicle.handle_datagram(bytes(script[k // 75].pack(mav)), PEER)
            t = vehicle.flight.time_s + 0.02
            vehicle.control(t)
            vehicle.fleet.step(0.02)
            vehicle.publish(t)
        assert vehicle.counters.handler_errors == 0
        assert np.all(np.isfinite(vehicle.fleet.pos[:1])) and np.all(np.isfinite(vehicle.fleet.vel[:1]))
        assert _answers(vehicle, sent)
