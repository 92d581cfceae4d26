"""A swarm spread over hosts (tests/multihost/hosts.py): on each host a Zenoh router, one
simvehicle process and an agent per vehicle, as an operator runs one swarm on several machines
(docs/multihost.md).

The routers are linked to each other, every pair once, through a relay on this side of the
hosts' links (:class:`~tests.faults.link_cutter.LinkCutter` with a delay): the first host's
router connects to the relay at its gateway, which passes the bytes on to the other host's
router ``delay_s`` later in each direction. Zenoh routes between the routers itself; cutting
every relay of one host cuts that host off the swarm's bus while its processes run on and
still talk to each other through their own router.

The test's ground-station client is a client of host 1's router; a
:class:`~tests.faults.vehicle_watch.VehicleWatch` reads every vehicle's own position stream
straight from its host, also while that host is cut off.
"""

from __future__ import annotations

import itertools
import signal
import subprocess
from pathlib import Path

import numpy as np

from agent.bus.session import SwarmBus
from groundstation.swarmspec import home_positions
from tests import processes
from tests.agent.swarm_harness import READY_TIMEOUT_S, Swarm, _bin, _read_ready
from tests.faults.link_cutter import LinkCutter
from tests.faults.vehicle_watch import VehicleWatch
from tests.multihost.hosts import Host, Hosts

ROUTER_PORT = 7447
STOP_TIMEOUT_S = 20.0


class HostedSwarm(Swarm):
    def __init__(self, hosts: Hosts, tmp_path: Path, *, per_host: int, speedup: float,
                 delay_s: float, offsets_ned_m: np.ndarray) -> None:
        super().__init__(per_host * len(hosts.hosts), tmp_path, speedup=speedup, name="multihost")
        self.hosts = hosts
        self.per_host = per_host
        self.delay_s = delay_s
        # homes in a row, west to east in the order of the formation's slots (as `up` lays
        # them out), so that no two paths cross while the shape forms
        self.homes = home_positions(self.origin, np.asarray(offsets_ned_m)[: self.n, 1])
        self.endpoint = self.router_endpoint(hosts[1])  # the ground station's router
        self.host_of = {uav_id: hosts[(uav_id - 1) // per_host + 1] for uav_id in range(1, self.n + 1)}
        self.relays: dict[tuple[int, int], LinkCutter] = {}
        self.routers: dict[int, subprocess.Popen] = {}
        self.fleets: dict[int, subprocess.Popen] = {}
        self.watch: VehicleWatch | None = None

    @staticmethod
    def router_endpoint(host: Host) -> str:
        return f"tcp/{host.address}:{ROUTER_PORT}"

    def ids_on(self, host: Host) -> list[int]:
        return [i for i, h in self.host_of.items() if h == host]

    # --- processes ---------------------------------------------------------------------

    def start(self) -> "HostedSwarm":
        for a, b in itertools.combinations(self.hosts, 2):
            self.relays[a.index, b.index] = LinkCutter(
                self.router_endpoint(b), listen_host=a.gateway, delay_s=self.delay_s)
        for host in self.hosts:
            connect = [arg for (a, _b), relay in self.relays.items() if a == host.index
                       for arg in ("--connect", relay.endpoint)]
            self.routers[host.index] = self._spawn(host.argv(
                _bin("groundstation"), "router", "--listen", self.router_endpoint(host), *connect),
                f"router-{host.index}.log")
        for host in self.hosts:
            _read_ready(self.routers[host.index], r"^router ready on ", 1, READY_TIMEOUT_S,
                        f"router of host {host.index}")
        for host in self.hosts:
            ids = self.ids_on(host)
            homes = [f"--home={','.join(repr(c) for c in self.homes[i - 1])}" for i in ids]
            self.fleets[host.index] = self._spawn(host.argv(
                _bin("simvehicle"), "--count", str(len(ids)), "--sysid", str(ids[0]),
                "--listen", f"udpin://{host.address}:0", *homes, "--speedup", str(self.speedup),
                "--seed", str(host.index)), f"simvehicle-{host.index}.log")
        for host in self.hosts:
            for m in _read_ready(self.fleets[host.index], r"sysid=(\d+) url=(\S+)", self.per_host,
                                 READY_TIMEOUT_S, f"simvehicle of host {host.index}"):
                self.urls[int(m.group(1))] = m.group(2)
        self.bus = SwarmBus(self.endpoint, self.name).open()
        self.bus.on_states(self._on_state)
        self.bus.on_stats(self._on_stats)
        for uav_id in sorted(self.urls):
            self.start_agent(uav_id, wait=False)
        for uav_id in sorted(self.urls):
            self.wait_agent_ready(uav_id)
        self.watch = VehicleWatch(self.urls, self.origin, self.speedup,
                                  local_hosts={i: h.gateway for i, h in self.host_of.items()})
        return self

    def start_agent(self, uav_id: int, *, wait: bool = True) -> subprocess.Popen:
        host = self.host_of[uav_id]
        proc = self._spawn(host.argv(
            _bin("swarm-agent"), "--id", str(uav_id), "--vehicle", self.urls[uav_id],
            "--zenoh", self.router_endpoint(host), "--swarm", self.name, "--speedup", str(self.speedup)),
            f"agent-{uav_id}.log")
        self.agents[uav_id] = proc
        if wait:
            self.wait_agent_ready(uav_id)
        return proc

    def cut(self, host: Host) -> None:
        """Cut every router link of ``host``: it is off the swarm's bus, its processes run on."""
        for pair, relay in self.relays.items():
            if host.index in pair:
                relay.cut()

    def restore(self, host: Host) -> None:
        for pair, relay in self.relays.items():
            if host.index in pair:
                relay.restore()

    def processes(self) -> dict[str, subprocess.Popen]:
        procs = {f"agent {i}": p for i, p in self.agents.items()}
        procs.update({f"router {k}": p for k, p in self.routers.items()})
        procs.update({f"simvehicle {k}": p for k, p in self.fleets.items()})
        return procs

    def stop(self) -> None:
        """Agents first (they close their sessions), then the bus, vehicles, routers, relays."""
        try:
            for proc in self.agents.values():
                processes.stop(proc, signal.SIGTERM, STOP_TIMEOUT_S)
            if self.bus is not None:
                self.bus.close()
            for proc in [*self.fleets.values(), *self.routers.values()]:
                processes.stop(proc, signal.SIGTERM, STOP_TIMEOUT_S)
        finally:
            for proc in self._procs:  # anything a failed start left
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
                if proc.stdout is not None:
                    proc.stdout.close()
            for helper in (self.watch, *self.relays.values()):
                if helper is not None:
                    helper.close()
