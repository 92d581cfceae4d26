"""End to end, one agent: started before its vehicle exists, then the vehicle appears; SIGTERM.

Real processes: `groundstation router`, `swarm-agent`, and later `simvehicle`, on free ports.
"""

from __future__ import annotations

import signal
import socket
import subprocess
import tempfile
from pathlib import Path

import pytest

from tests.agent.swarm_harness import Swarm, _bin, _read_ready

pytestmark = pytest.mark.e2e


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_agent_waits_for_its_vehicle_reports_it_missing_and_leaves_cleanly():
    swarm = Swarm(1, Path(tempfile.mkdtemp(prefix="agent-e2e-link-")), speedup=2.0, name="link")
    port = free_udp_port()
    vehicle = None
    try:
        swarm.router = swarm._spawn([_bin("groundstation"), "router", "--listen", swarm.endpoint],
                                    "router.log")
        _read_ready(swarm.router, r"^router ready on ", 1, 120, "router")
        from agent.bus.session import SwarmBus

        swarm.bus = SwarmBus(swarm.endpoint, swarm.name).open()
        swarm.bus.on_states(swarm._on_state)
        swarm.bus.on_stats(swarm._on_stats)
        watcher = swarm.bus.watch_presence()
        swarm.urls[1] = f"udpout://127.0.0.1:{port}"
        agent = swarm.start_agent(1)
        swarm.set_origin()
        # no vehicle yet: the agent is present, says its vehicle link is down, publishes no state
        stats = swarm.wait_for(lambda _, st: 1 in st and st[1], 30, "stats from agent 1")
        assert not stats.vehicle_link_up and stats.vehicle_unhealthy_steps > 0
        assert watcher.wait_present({1}, 10)
        assert 1 not in swarm.latest

        vehicle = swarm._spawn([_bin("simvehicle"), "--instance", "0", "--sysid", "1",
                                "--listen", f"udpin://127.0.0.1:{port}", "--speedup", "2.0"],
                               "simvehicle.log")
        _read_ready(vehicle, r"sysid=1 ", 1, 120, "simvehicle")
        state = swarm.wait_for(lambda st, _: 1 in st and st[1].healthy and st[1], 60,
                               "agent 1 flying its vehicle's state")
        assert state.autopilot == "ardupilot" and state.mode == "idle"
        swarm.wait_for(lambda _, st: st[1].vehicle_link_up, 30, "stats saying the link is up")

        agent.send_signal(signal.SIGTERM)
        assert agent.wait(timeout=30) == 0
        assert watcher.wait_absent({1}, 10)  # its Zenoh session closed: presence gone at once
        assert "agent 1 stopping" in swarm.agent_log(1)
    finally:
        swarm.vehicles = vehicle
        swarm.stop()


def test_bad_command_line_is_refused_clearly():
    out = subprocess.run([_bin("swarm-agent"), "--id", "1", "--vehicle", "bogus://x"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "unknown scheme 'bogus'" in out.stderr
    out = subprocess.run([_bin("swarm-agent"), "--id", "300", "--vehicle", "udpout://127.0.0.1:1"],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "UAV id must be 1..254" in out.stderr
    out = subprocess.run([_bin("swarm-agent"), "--id", "1", "--vehicle", "udpout://127.0.0.1:1",
                          "--zenoh", "/nonexistent.json5"], capture_output=True, text=True, timeout=60)
    assert out.returncode == 2 and "neither a Zenoh endpoint" in out.stderr
