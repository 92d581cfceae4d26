"""The compose healthchecks' probes against real services: a simvehicle, a Zenoh router and
an agent's liveliness token (from a real SwarmBus)."""

from __future__ import annotations

import socket

import pytest

from agent.bus.session import SwarmBus
from groundstation.launcher import ProcessSpec, Supervisor
from groundstation.probe import main as probe
from groundstation.swarmspec import ROUTER_READY, VEHICLE_READY, program_path


def free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def services(tmp_path):
    udp, tcp = free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_STREAM)
    with Supervisor(tmp_path) as sup:
        sup.start_all([
            ProcessSpec("vehicle", (program_path("simvehicle"), "--listen",
                                    f"udpin://127.0.0.1:{udp}"), VEHICLE_READY),
            ProcessSpec("router", (program_path("groundstation"), "router", "--listen",
                                   f"tcp/127.0.0.1:{tcp}"), ROUTER_READY),
        ], ready_timeout_s=60)
        yield udp, tcp


def test_probes_tell_healthy_from_not(services, capsys):
    udp, tcp = services
    assert probe(["mavlink", f"udpout://127.0.0.1:{udp}"]) == 0
    assert probe(["tcp", f"127.0.0.1:{tcp}"]) == 0
    assert probe(["--timeout", "0.5", "tcp", f"127.0.0.1:{free_port(socket.SOCK_STREAM)}"]) == 1
    assert probe(["--timeout", "0.5", "mavlink",
                  f"udpout://127.0.0.1:{free_port(socket.SOCK_DGRAM)}"]) == 1
    zenoh = f"tcp/127.0.0.1:{tcp}"
    args = ["--timeout", "2", "presence", "--zenoh", zenoh, "--swarm", "probe", "--id", "3"]
    assert probe(args) == 1  # nobody holds UAV 3's token yet
    with SwarmBus(zenoh, "probe") as bus:
        bus.declare_presence(3)
        assert probe(args) == 0
    assert capsys.readouterr().out.split() == ["healthy", "healthy", "unhealthy", "unhealthy",
                                               "unhealthy", "healthy"]
