"""MAVLink signing with the keys `keys init` makes: a real simvehicle process started with
``--signing-key`` and clients over their own UDP sockets (pymavlink's v2 dialect).

A rogue's datagrams are sent before a signed client's request; the vehicle reads its socket in
order and answers in order, so the first heartbeat after that request's ACK shows the vehicle
after it judged the rogue's frames: not armed means refused, not slow.
"""

from __future__ import annotations

import random

import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from groundstation.keys import SwarmSecretsSpec, init_secrets
from tests.security.mav_clients import (MavClient, SimVehicleProcess, is_ack, is_armed, signing_now,
                                        vehicle_heartbeat)

pytestmark = pytest.mark.timeout(120)

ARM = mavlink2.MAV_CMD_COMPONENT_ARM_DISARM
REQUEST_MESSAGE = mavlink2.MAV_CMD_REQUEST_MESSAGE
ROGUE_KEY = random.Random(7).randbytes(32)


class Vehicle:
    """A simvehicle process and the clients that talk to it, closed together."""

    def __init__(self, *args: str) -> None:
        self.process = SimVehicleProcess(*args)
        self.port = self.process.port
        self.clients: list[MavClient] = []

    def client(self, key: bytes | None, **kw) -> MavClient:
        self.clients.append(MavClient(self.port, key, **kw))
        return self.clients[-1]

    def close(self) -> None:
        for c in self.clients:
            c.close()
        self.process.stop()


@pytest.fixture
def key(tmp_path) -> tuple[bytes, str]:
    layout = init_secrets(tmp_path / "secrets", SwarmSecretsSpec(vehicles=1, swarm="sec"))
    return layout.signing_key(1).read_bytes(), str(layout.signing_key(1))


@pytest.fixture
def vehicles():
    started: list[Vehicle] = []
    yield lambda *args: started.append(Vehicle(*args, "--seed", "1")) or started[-1]
    for v in started:
        v.close()


def _state_after(gcs: MavClient):
    """Armed or not, once the vehicle has read everything `gcs` and others sent before now."""
    gcs.mav.command_long_send(1, 1, REQUEST_MESSAGE, 0, mavlink2.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
                              0, 0, 0, 0, 0, 0)
    assert gcs.wait_for(is_ack(REQUEST_MESSAGE)) is not None
    heartbeat = gcs.wait_for(vehicle_heartbeat)
    assert heartbeat is not None
    return is_armed(heartbeat)


def _rogue_arms(rogue: MavClient) -> None:
    for _ in range(5):
        rogue.heartbeat()
        rogue.arm(target=1)


@pytest.mark.parametrize("rogue_key", [None, ROGUE_KEY], ids=["unsigned", "wrong-key"])
def test_a_signed_vehicle_obeys_only_frames_signed_with_its_key(vehicles, key, rogue_key):
    vehicle = vehicles("--signing-key", key[1])
    legit = vehicle.client(key[0])
    heartbeat = legit.wait_for(vehicle_heartbeat)
    assert heartbeat is not None and heartbeat._signed  # the vehicle signs what it sends
    rogue = vehicle.client(rogue_key, sysid=254)  # another GCS id: its own signing stream
    _rogue_arms(rogue)
    assert _state_after(legit) is False
    assert not [m for m in rogue.drain() if is_ack(ARM)(m)]

    legit.arm(target=1)  # the control: the same command, signed, is obeyed
    assert legit.wait_for(is_ack(ARM, mavlink2.MAV_RESULT_ACCEPTED)) is not None
    assert _state_after(legit) is True


def test_without_a_signing_key_the_same_rogue_arms_the_vehicle(vehicles):
    # What signing is for, and the control that the test above would see a rogue's success.
    vehicle = vehicles()
    observer, rogue = vehicle.client(None), vehicle.client(None, sysid=254)
    assert observer.wait_for(vehicle_heartbeat) is not None
    _rogue_arms(rogue)
    assert rogue.wait_for(is_ack(ARM, mavlink2.MAV_RESULT_ACCEPTED)) is not None
    assert _state_after(observer) is True


def test_a_replayed_signed_frame_is_refused(vehicles, key):
    vehicle = vehicles("--signing-key", key[1])
    legit = vehicle.client(key[0])
    assert legit.wait_for(vehicle_heartbeat) is not None
    # Capture a genuine signed arm command without delivering it; the vehicle then sees newer
    # frames of the same stream, and the capture is replayed from another address.
    captured = bytearray()
    deliver = legit.mav.file.write
    legit.mav.file.write = captured.extend
    legit.arm(target=1)
    legit.mav.file.write = deliver
    assert _state_after(legit) is False
    replayer = vehicle.client(None, sysid=253)
    for _ in range(2):
        replayer.sock.sendto(bytes(captured), ("127.0.0.1", vehicle.port))
    assert _state_after(legit) is False


def test_a_sender_without_the_key_cannot_lock_a_signed_client_out(vehicles, key):
    vehicle = vehicles("--signing-key", key[1])
    legit = vehicle.client(key[0])
    assert legit.wait_for(vehicle_heartbeat) is not None
    # The legitimate client's (link id, system, component), a timestamp an hour ahead and a
    # made-up key: the signature is wrong; the timestamp is what would hurt. (pymavlink 2.4's
    # own check_signature moves the stream's window before checking the signature.)
    forger = vehicle.client(ROGUE_KEY)
    forger.mav.signing.timestamp = signing_now() + 3600 * 100_000
    forger.heartbeat()
    legit.arm(target=1)
    assert legit.wait_for(is_ack(ARM, mavlink2.MAV_RESULT_ACCEPTED), timeout_s=5) is not None
