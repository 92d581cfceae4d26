"""Fixtures of the bus tests: real Zenoh routers on free loopback ports."""

from __future__ import annotations

import queue
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest
import zenoh

from agent.bus import zconfig
from tests import processes

READY_TIMEOUT_S = 30.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def free_endpoint() -> str:
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def router():
    """An in-process router (a session opened in router mode); yields its endpoint."""
    endpoint = free_endpoint()
    with zenoh.open(zconfig.router_config([endpoint])):
        yield endpoint


def spawn(args: list[str]) -> subprocess.Popen:
    """Start ``args`` with its stdout lines collected by a reader thread (``proc.lines``)."""
    proc = processes.popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    proc.lines = queue.Queue()  # type: ignore[attr-defined]

    def pump() -> None:
        for line in proc.stdout:
            proc.lines.put(line)  # type: ignore[attr-defined]
        proc.lines.put(None)  # type: ignore[attr-defined]  # EOF

    threading.Thread(target=pump, daemon=True).start()
    return proc


def read_line_until(proc: subprocess.Popen, predicate, timeout_s: float) -> str:
    """The first stdout line of a ``spawn``ed process satisfying ``predicate``."""
    deadline = time.monotonic() + timeout_s
    while True:
        remaining = deadline - time.monotonic()
        try:
            line = proc.lines.get(timeout=max(0.0, remaining))  # type: ignore[attr-defined]
        except queue.Empty:
            line = None
            remaining = 0.0
        if line is None:
            proc.lines.put(None) if remaining > 0 else None  # type: ignore[attr-defined]
            stderr = ""
            if proc.poll() is not None:
                stderr = proc.stderr.read()[-2000:]
            raise AssertionError(
                f"no expected line from {proc.args} within {timeout_s} s (rc={proc.poll()}) {stderr}"
            )
        if predicate(line):
            return line


def start_router_process(endpoint: str) -> subprocess.Popen:
    # the router module itself: `groundstation router` minus loading every other command
    proc = spawn([sys.executable, "-m", "groundstation.commands.router", "--listen", endpoint])
    read_line_until(proc, lambda line: line.startswith("router ready on "), READY_TIMEOUT_S)
    return proc


def stop(proc: subprocess.Popen, sig: int = signal.SIGTERM, timeout_s: float = 10.0) -> int:
    return processes.stop(proc, sig, timeout_s, strict=True)


@pytest.fixture
def router_process():
    """A real `groundstation router` subprocess; yields (endpoint, process)."""
    endpoint = free_endpoint()
    proc = start_router_process(endpoint)
    try:
        yield endpoint, proc
    finally:
        stop(proc)
        proc.stdout.close()
        proc.stderr.close()
