"""Bounded floods for resource tests: bus messages on state keys, and UDP datagrams.

Both are seeded, bounded in count and in time, and go to loopback only.

The bus flood runs in its own process (``python -m tests.faults.floods ENDPOINT SWARM COUNT
MAX_S SEED [state|intruder|bad [ID]]``), so the test process's own subscriber is not what slows it down.
``intruder`` puts valid intruder tracks far away, each under a name of its own (what an agent
keeps by name). ``state`` (the default) puts, in a seeded mix, on ``swarm/<s>/uav/<id>/state``:

- valid ``UavState``s of UAV ids FAKE_IDS (not in the swarm, far away), so they pass every
  check and reach the neighbour tables: the flooder holds their presence tokens and no region
  token, as members that every agent takes wherever they are (agent.interest), the most a
  flood of members can reach;
- garbage bytes, JSON that is not a state, a state whose sender is not the key's id, a NaN,
  and an over-size payload (over MAX_PAYLOAD_BYTES), all of which must be counted and dropped.

``bad`` puts only those bad kinds, COUNT of them, without shedding any (see bad_messages), on
the state key of swarm member ID: one the target agent listens to from before the first.

It prints ``flooded N messages in T s``.
"""

from __future__ import annotations

import json
import socket
import sys
import time

import numpy as np
import zenoh
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from agent.bus import keys
from agent.bus.payloads import MAX_PAYLOAD_BYTES, IntruderTrack, UavState, encode
from agent.bus.zconfig import client_config

FAKE_IDS = range(200, 255)
FAR_NORTH_M = 5000.0  # fake UAVs stand this far off: out of every sensing radius


def bus_messages(swarm: str, count: int, seed: int, *, bad_only: bool = False, ids=FAKE_IDS):
    """(key, payload) pairs of the bus flood on the state keys of ``ids``, about half of them
    valid (none: ``bad_only``)."""
    rng = np.random.default_rng(seed)
    oversize = b"{" + b" " * (MAX_PAYLOAD_BYTES + 16) + b"}"
    for k in range(count):
        uav_id = int(ids[k % len(ids)])
        key = keys.state_key(swarm, uav_id)
        kind = 4 + k % 4 if bad_only else k % 8
        if kind < 4:
            state = UavState(id=uav_id, seq=k, stamp_s=time.time(), pos_ned_m=(FAR_NORTH_M, float(uav_id), -10.0),
                             vel_ned_mps=(0.0, 0.0, 0.0), mode="formation")
            yield key, encode(state)
        elif kind == 4:
            yield key, rng.bytes(int(rng.integers(1, 400)))
        elif kind == 5:
            liar = 7 if uav_id != 7 else 8
            yield key, json.dumps({"v": 1, "type": "state", "sender": str(liar), "id": liar, "seq": k,
                                   "stamp_s": time.time(), "pos_ned_m": [0, 0, 0],
                                   "vel_ned_mps": [0, 0, 0]}).encode()
        elif kind == 6:
            yield key, (b'{"v":1,"type":"state","sender":"%d","id":%d,"seq":1,"stamp_s":1,'
                        b'"pos_ned_m":[NaN,0,0],"vel_ned_mps":[0,0,0]}' % (uav_id, uav_id))
        else:
            yield key, oversize if k % 64 == 7 else b"[" * 5_000  # nested deeper than the JSON reader recurses


def intruder_messages(swarm: str, count: int, seed: int):
    """(key, payload) pairs of valid intruder tracks, far off, each with a new name."""
    for k in range(count):
        track = IntruderTrack(name=f"flood-{seed}-{k}", pos_ned_m=(FAR_NORTH_M, float(k % 100), -10.0),
                              vel_ned_mps=(0.0, 0.0, 0.0), radius_m=1.0, stamp_s=time.time())
        yield keys.intruder_key(swarm, track.name), encode(track)


def bad_messages(swarm: str, count: int, seed: int, on_id: int):
    """Only the bad kinds of :func:`bus_messages`, on member ``on_id``'s state key, sent
    reliably (``bad``): every one reaches its subscribers, so a subscriber's count is exact."""
    return bus_messages(swarm, count, seed, bad_only=True, ids=[on_id])


def flood_bus(endpoint: str, swarm: str, count: int, max_s: float, seed: int,
              kind: str = "state", on_id: str | None = None) -> tuple[int, float]:
    messages = {"state": bus_messages, "intruder": intruder_messages,
                "bad": lambda *a: bad_messages(*a, int(on_id))}[kind]
    # A flood sheds under congestion; the "bad" set waits for room instead (and is not express,
    # so the router's queues hold it in batches).
    reliable = kind == "bad"
    congestion = zenoh.CongestionControl.BLOCK if reliable else zenoh.CongestionControl.DROP
    t0 = time.monotonic()
    sent = 0
    with zenoh.open(client_config(endpoint)) as session:
        if kind == "state":  # the fake UAVs as members (held until the session closes)
            present = [session.liveliness().declare_token(keys.presence_key(swarm, i)) for i in FAKE_IDS]
        publishers: dict[str, zenoh.Publisher] = {}
        for key, payload in messages(swarm, count, seed):
            if kind == "intruder":  # one put per name: no publisher to keep per key
                session.put(key, payload, congestion_control=congestion, express=True)
            else:
                pub = publishers.get(key)
                if pub is None:
                    pub = publishers[key] = session.declare_publisher(
                        key, congestion_control=congestion, express=not reliable)
                pub.put(payload)
            sent += 1
            if time.monotonic() - t0 > max_s:
                break
        if kind == "state":
            for token in present:
                token.undeclare()
    return sent, time.monotonic() - t0


def mavlink_datagrams(count: int, seed: int, target_sysid: int):
    """Datagrams of the UDP flood: valid frames (GCS heartbeats, a command for another
    system), truncated and corrupted frames, and random bytes."""
    rng = np.random.default_rng(seed)
    mav = mavlink2.MAVLink(None, srcSystem=252, srcComponent=190)
    heartbeat = mav.heartbeat_encode(mavlink2.MAV_TYPE_GCS, mavlink2.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(mav)
    other = mav.command_long_encode(target_sysid + 1, 1, mavlink2.MAV_CMD_COMPONENT_ARM_DISARM,
                                    0, 1, 0, 0, 0, 0, 0, 0).pack(mav)
    for k in range(count):
        kind = k % 5
        if kind == 0:
            yield heartbeat
        elif kind == 1:
            yield other
        elif kind == 2:
            yield heartbeat[: int(rng.integers(1, len(heartbeat)))]
        elif kind == 3:
            bad = bytearray(other)
            bad[int(rng.integers(1, len(bad)))] ^= 0xFF
            yield bytes(bad)
        else:
            yield rng.bytes(int(rng.integers(1, 1400)))


def flood_udp(address: tuple[str, int], count: int, max_s: float, *, seed: int, target_sysid: int,
              sources: int = 1) -> tuple[int, float]:
    """Send ``count`` datagrams to ``address`` from ``sources`` sockets (round robin)."""
    assert address[0] == "127.0.0.1"
    socks = []
    t0 = time.monotonic()
    sent = 0
    try:
        for _ in range(sources):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            s.setblocking(False)
            socks.append(s)
        for k, datagram in enumerate(mavlink_datagrams(count, seed, target_sysid)):
            try:
                socks[k % sources].sendto(datagram, address)
                sent += 1
            except (BlockingIOError, ConnectionRefusedError):
                pass  # a full send buffer or an ICMP error of an earlier datagram
            if time.monotonic() - t0 > max_s:
                break
    finally:
        for s in socks:
            s.close()
    return sent, time.monotonic() - t0


def main(argv: list[str]) -> int:
    endpoint, swarm, count, max_s, seed, *kind = argv
    sent, took_s = flood_bus(endpoint, swarm, int(count), float(max_s), int(seed), *kind)
    print(f"flooded {sent} messages in {took_s:.1f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
