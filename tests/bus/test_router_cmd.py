"""`groundstation router` as a real process: ready line, clients talk through it, clean exit
on SIGINT and SIGTERM, clear errors for bad endpoints and a port in use."""

from __future__ import annotations

import queue
import signal
import socket
import subprocess
import sys
import time

import pytest

from agent.bus import payloads as p
from agent.bus.session import SwarmBus
from tests.bus.conftest import READY_TIMEOUT_S, free_endpoint, free_port, read_line_until, spawn, stop

pytestmark = pytest.mark.e2e


@pytest.mark.signals
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_router_serves_clients_and_closes_cleanly(sig):
    a_ep, b_ep = free_endpoint(), free_endpoint()
    proc = spawn([sys.executable, "-m", "groundstation.cli", "router", "--listen", a_ep, "--listen", b_ep])
    try:
        ready = read_line_until(proc, lambda l: l.startswith("router ready on "), READY_TIMEOUT_S)
        assert ready.split()[3:5] == [a_ep, b_ep]
        # clients on the two endpoints hear each other through the router
        with SwarmBus(a_ep, "r") as a, SwarmBus(b_ep, "r") as b:
            got: queue.Queue = queue.Queue()
            b.on_states(lambda obj, r: got.put(obj))
            deadline = time.monotonic() + READY_TIMEOUT_S
            seq = 0
            while True:
                a.publish(p.UavState(id=1, seq=seq, stamp_s=time.time(), pos_ned_m=[0, 0, 0], vel_ned_mps=[0, 0, 0]))
                try:
                    assert got.get(timeout=0.05).id == 1
                    break
                except queue.Empty:
                    seq += 1
                    assert time.monotonic() < deadline
        rc = stop(proc, sig, timeout_s=READY_TIMEOUT_S)
        assert rc == 0
        assert read_line_until(proc, lambda l: l.startswith("router closed"), 1.0)
    finally:
        stop(proc, signal.SIGKILL)
        proc.stdout.close()
        proc.stderr.close()


def test_linked_routers_carry_a_swarm_between_their_clients():
    # one router per host, the second linked to the first: Zenoh routes between them
    a_ep, b_ep = free_endpoint(), free_endpoint()
    a = spawn([sys.executable, "-m", "groundstation.commands.router", "--listen", a_ep])
    b = spawn([sys.executable, "-m", "groundstation.commands.router", "--listen", b_ep, "--connect", a_ep])
    try:
        for proc in (a, b):
            read_line_until(proc, lambda l: l.startswith("router ready on "), READY_TIMEOUT_S)
        with SwarmBus(a_ep, "r") as on_a, SwarmBus(b_ep, "r") as on_b:
            got: queue.Queue = queue.Queue()
            on_a.on_states(lambda obj, r: got.put(obj), ids={2})
            deadline = time.monotonic() + READY_TIMEOUT_S
            seq = 0
            while True:
                on_b.publish(p.UavState(id=2, seq=seq, stamp_s=time.time(), pos_ned_m=[0, 0, 0],
                                        vel_ned_mps=[0, 0, 0]))
                try:
                    assert got.get(timeout=0.05).id == 2
                    break
                except queue.Empty:
                    seq += 1
                    assert time.monotonic() < deadline, "no state across the linked routers"
    finally:
        for proc in (b, a):
            stop(proc)
            proc.stdout.close()
            proc.stderr.close()


@pytest.mark.parametrize(
    ("args", "why"),
    [
        (["--listen", "localhost:7447"], "not a Zenoh endpoint"),
        (["--listen", "tcp/127.0.0.1:0"], "explicit port"),
        (["--listen", "tcp/127.0.0.1:99999"], "HOST:PORT"),
        (["--config", "/no/such/router.json5"], "no such Zenoh config file"),
        (["--config", "x.json5", "--listen", "tcp/127.0.0.1:7447"], "not both"),
        (["--config", "x.json5", "--connect", "tcp/127.0.0.1:7447"], "not both"),
        (["--connect", "10.0.0.2:7447"], "not a Zenoh endpoint"),
    ],
)
def test_bad_arguments_exit_2_with_a_clear_message(args, why, capsys):
    from groundstation.cli import main

    assert main(["router", *args]) == 2
    err = capsys.readouterr().err
    assert why in err and err.startswith("groundstation router: error:")


def test_port_in_use_is_a_clear_error(capsys):
    from groundstation.cli import main

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        assert main(["router", "--listen", f"tcp/127.0.0.1:{port}"]) == 2
    assert f"cannot start the router on tcp/127.0.0.1:{port}" in capsys.readouterr().err


def test_module_entry_point_reports_errors_too():
    out = subprocess.run(
        [sys.executable, "-m", "groundstation.commands.router", "--listen", "nope"],
        capture_output=True, text=True, timeout=READY_TIMEOUT_S,
    )
    assert out.returncode == 2 and "not a Zenoh endpoint" in out.stderr


def test_router_from_a_config_file(tmp_path):
    port = free_port()
    conf = tmp_path / "router.json5"
    conf.write_text(f'{{ mode: "router", listen: {{ endpoints: ["tcp/127.0.0.1:{port}"] }} }}')
    proc = spawn([sys.executable, "-m", "groundstation.cli", "router", "--config", str(conf)])
    try:
        ready = read_line_until(proc, lambda l: l.startswith("router ready on "), READY_TIMEOUT_S)
        assert f"tcp/127.0.0.1:{port}" in ready
        with SwarmBus(f"tcp/127.0.0.1:{port}", "r") as bus:
            assert bus.routers()
        assert stop(proc, signal.SIGTERM, timeout_s=READY_TIMEOUT_S) == 0
    finally:
        stop(proc, signal.SIGKILL)
        proc.stdout.close()
        proc.stderr.close()
