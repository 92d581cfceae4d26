"""The end-to-end swarm of tests/agent/swarm_harness.py, with the handles fault tests need.

:class:`FaultSwarm` extends :class:`~tests.agent.swarm_harness.Swarm`:

- the last UAV's vehicle runs as its own simvehicle process (``--listen/--sysid/--home``,
  standing where ``--count`` would have put it), so it can be restarted alone;
- the router can be restarted on the same endpoint;
- one agent (``cut_id``, None: none) reaches the router through a :class:`LinkCutter`, so its
  links to all its neighbours can be cut and restored while every process keeps running;
- a :class:`VehicleWatch` records every vehicle's position from the vehicles themselves.
"""

from __future__ import annotations

import signal
import subprocess
from pathlib import Path

from agent.maths.geodesy import ned_to_global
from simvehicle.config import SPACING_EAST_M
from tests import processes
from tests.agent.swarm_harness import READY_TIMEOUT_S, Swarm, _bin, _read_ready
from tests.faults.link_cutter import LinkCutter
from tests.faults.vehicle_watch import VehicleWatch

STOP_TIMEOUT_S = 20.0


def rss_kib(pid: int) -> int:
    """Resident set size of process ``pid`` in KiB (VmRSS of /proc/PID/status)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    raise AssertionError(f"no VmRSS for pid {pid}")


def udp_ports_of(pid: int) -> list[int]:
    """Local ports of the IPv4 UDP sockets process ``pid`` holds (its fds' inodes looked up
    in /proc/net/udp)."""
    inodes = set()
    for fd in Path(f"/proc/{pid}/fd").iterdir():
        try:
            target = fd.readlink().name
        except OSError:
            continue
        if target.startswith("socket:["):
            inodes.add(target[8:-1])
    ports = []
    for line in Path(f"/proc/{pid}/net/udp").read_text().splitlines()[1:]:
        cols = line.split()
        if cols[9] in inodes:
            ports.append(int(cols[1].rsplit(":", 1)[1], 16))
    return ports


def _stop(proc: subprocess.Popen | None, sig: int = signal.SIGTERM) -> None:
    if proc is not None:
        processes.stop(proc, sig, STOP_TIMEOUT_S)


class FaultSwarm(Swarm):
    def __init__(self, n: int, tmp_path: Path, *, speedup: float, cut_id: int | None, alone=(),
                 **kwargs) -> None:
        # the cut agent reaches the router through its own relay: a process of its own
        super().__init__(n - 1, tmp_path, speedup=speedup,  # the --count process
                         alone={*alone, *([cut_id] if cut_id is not None else [])}, **kwargs)
        self.ids = list(range(1, n + 1))
        self.solo_id = n
        self.solo: subprocess.Popen | None = None
        self.cut_id = cut_id
        self.cutter: LinkCutter | None = None
        self.watch: VehicleWatch | None = None

    # --- processes ---------------------------------------------------------------------

    def start(self) -> "FaultSwarm":
        if self.cut_id is not None:
            self.cutter = LinkCutter(self.endpoint)
        self._start_solo("udpin://127.0.0.1:0")
        super().start()  # agents for every url, the solo vehicle's included
        self.watch = VehicleWatch(self.urls, self.origin, self.speedup)
        return self

    def _start_solo(self, listen: str) -> None:
        lat, lon, alt = ned_to_global([0.0, SPACING_EAST_M * (self.solo_id - 1), 0.0], self.origin)
        self.solo = self._spawn(
            [_bin("simvehicle"), "--listen", listen, "--sysid", str(self.solo_id),
             f"--home={float(lat)!r},{float(lon)!r},{float(alt)!r}", "--speedup", str(self.speedup),
             "--autopilot", self.autopilot, "--seed", "2"], "simvehicle-solo.log")
        (m,) = _read_ready(self.solo, r"sysid=(\d+) url=(\S+)", 1, READY_TIMEOUT_S, "solo simvehicle")
        self.urls[int(m.group(1))] = m.group(2)

    def start_agent(self, uav_id: int, *, wait: bool = True,
                    env: dict[str, str] | None = None) -> subprocess.Popen:
        if uav_id != self.cut_id:
            return super().start_agent(uav_id, wait=wait, env=env)
        # The harness builds the agent's command line from self.endpoint: point it at the
        # relay for this one agent.
        router, self.endpoint = self.endpoint, self.cutter.endpoint
        try:
            return super().start_agent(uav_id, wait=wait, env=env)
        finally:
            self.endpoint = router

    def kill_vehicle(self) -> int:
        """SIGKILL the solo vehicle's process (an autopilot that crashed)."""
        self.solo.kill()
        return self.solo.wait(timeout=STOP_TIMEOUT_S)

    def start_vehicle(self) -> None:
        """A fresh solo vehicle on the same port: it boots on the ground, disarmed."""
        assert self.solo.poll() is not None
        port = self.urls[self.solo_id].rsplit(":", 1)[1]
        self._start_solo(f"udpin://127.0.0.1:{port}")

    def restart_router(self) -> int:
        """Stop the router (SIGTERM, as an operator would) and start a new one on the same
        endpoint; returns the old router's exit code."""
        old = self.router
        _stop(old)
        self.router = self._spawn([_bin("groundstation"), "router", "--listen", self.endpoint], "router.log")
        _read_ready(self.router, r"^router ready on ", 1, READY_TIMEOUT_S, "restarted router")
        return old.returncode

    def processes(self) -> dict[str, subprocess.Popen]:
        """Every process the swarm runs now, by name."""
        procs = {f"agent {i}": p for i, p in self.agents.items()}
        procs.update({"router": self.router, "simvehicle": self.vehicles, "solo simvehicle": self.solo})
        return procs

    def stop(self) -> None:
        try:
            super().stop()
        finally:
            _stop(self.solo)
            for helper in (self.watch, self.cutter):
                if helper is not None:
                    helper.close()
