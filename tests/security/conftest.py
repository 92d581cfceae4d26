"""Fixtures of the security tests: a fresh secret set and a real router process opened from it."""

from __future__ import annotations

import socket
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from agent.bus.session import SwarmBus
from groundstation.keys import Endpoint, SecretsLayout, SwarmSecretsSpec, init_secrets
from tests import processes

SWARM = "sec"
VEHICLES = 3


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class RouterProcess:
    """`groundstation router --config FILE` in its own process, stopped by its own handle."""

    def __init__(self, config: Path, *, _args: tuple[str, ...] = ()) -> None:
        args = _args or ("--config", str(config))
        self.proc = subprocess.Popen([sys.executable, "-m", "groundstation.cli", "router", *args],
                                     stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        ready = threading.Event()
        threading.Thread(target=lambda: self.proc.stdout.readline().startswith("router ready")
                         and ready.set(), daemon=True).start()
        if not ready.wait(30):
            self.stop()
            raise RuntimeError(f"router did not start: {self.proc.stderr.read()[-2000:]}")

    @classmethod
    def listening(cls, endpoint: str) -> "RouterProcess":
        """A plain (insecure) router on `endpoint`."""
        return cls(Path(), _args=("--listen", endpoint))

    def stop(self) -> None:
        processes.stop(self.proc, timeout_s=15)
        self.proc.stdout.close()
        self.proc.stderr.close()


def make_secure_swarm(root: Path, **spec_fields) -> SecretsLayout:
    spec = SwarmSecretsSpec(vehicles=VEHICLES, swarm=SWARM,
                            listen=Endpoint("127.0.0.1", free_port()), **spec_fields)
    return init_secrets(root, spec)


@pytest.fixture(scope="module")
def layout(tmp_path_factory) -> SecretsLayout:
    return make_secure_swarm(tmp_path_factory.mktemp("secrets") / "swarm")


@pytest.fixture(scope="module")
def router(layout):
    proc = RouterProcess(layout.router_config)
    yield proc
    proc.stop()


@pytest.fixture
def buses(layout, router):
    """Open buses of the ground station and agents 1..3, each with its own credentials."""
    opened: dict[str, SwarmBus] = {}
    try:
        for user in ("groundstation", "uav-1", "uav-2", "uav-3"):
            opened[user] = SwarmBus(str(layout.client_config(user)), swarm=SWARM).open()
        yield opened
    finally:
        for bus in opened.values():
            bus.close()
