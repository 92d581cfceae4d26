"""Health probes of a swarm's services, for compose healthchecks (exit 0 healthy, 1 not).

    python -m groundstation.probe mavlink udpout://127.0.0.1:14560   a vehicle answers
    python -m groundstation.probe tcp 127.0.0.1:7447                  a router accepts
    python -m groundstation.probe presence --zenoh E --swarm S --id I agent I is on the bus

Each probe checks the service does its job (answers MAVLink, accepts connections, holds its
liveliness token), not merely that its process exists.
"""

from __future__ import annotations

import argparse
import socket
import sys
import time
from urllib.parse import urlsplit

MAV_TYPE_GCS = 6
MAV_AUTOPILOT_INVALID = 8


def mavlink(url: str, timeout_s: float) -> bool:
    """True when the vehicle at a udpout:// URL answers our heartbeat with MAVLink."""
    from pymavlink.dialects.v20 import common as mavlink2

    # a healthcheck runs every few seconds in every container: no heavier import than this
    parts = urlsplit(url)
    if parts.scheme != "udpout" or not parts.hostname or not parts.port:
        raise SystemExit(f"probe mavlink: expected udpout://HOST:PORT, got {url!r}")
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.settimeout(timeout_s)
        sock.connect((parts.hostname, parts.port))
        mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
        mav.robust_parsing = True
        sock.send(mav.heartbeat_encode(MAV_TYPE_GCS, MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(mav))
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            sock.settimeout(max(0.01, deadline - time.monotonic()))
            try:
                data = sock.recv(65535)
            except (TimeoutError, ConnectionRefusedError):
                return False
            if mav.parse_buffer(data):
                return True
    return False


def tcp(host_port: str, timeout_s: float) -> bool:
    host, _, port = host_port.rpartition(":")
    try:
        with socket.create_connection((host, int(port)), timeout=timeout_s):
            return True
    except OSError:
        return False


def presence(zenoh_spec: str, swarm: str, uav_id: int, timeout_s: float) -> bool:
    """True when agent ``uav_id`` holds its liveliness token."""
    import zenoh

    from agent.bus import keys, zconfig

    with zenoh.open(zconfig.client_config(zenoh_spec)) as session:
        replies = session.liveliness().get(keys.presence_key(swarm, uav_id), timeout=timeout_s)
        return any(reply.ok is not None for reply in replies)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m groundstation.probe", description=__doc__)
    parser.add_argument("--timeout", type=float, default=3.0, help="seconds (default 3)")
    sub = parser.add_subparsers(dest="kind", required=True)
    sub.add_parser("mavlink").add_argument("url")
    sub.add_parser("tcp").add_argument("host_port")
    p = sub.add_parser("presence")
    p.add_argument("--zenoh", required=True)
    p.add_argument("--swarm", required=True)
    p.add_argument("--id", type=int, required=True)
    args = parser.parse_args(argv)
    if args.kind == "mavlink":
        ok = mavlink(args.url, args.timeout)
    elif args.kind == "tcp":
        ok = tcp(args.host_port, args.timeout)
    else:
        ok = presence(args.zenoh, args.swarm, args.id, args.timeout)
    print("healthy" if ok else "unhealthy")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
