"""A real local swarm for end-to-end tests: a router, simvehicles and swarm-agents as processes.

Everything on loopback with ports the OS picked free; every process is stopped by its own
handle. The agents run one per process, or co-hosted (``swarm-agent --ids``) in processes of
``agents_per_process`` UAVs each; the environment variable SWARM_TEST_AGENTS_PER_PROCESS sets
the default, so that any test of this harness runs co-hosted unchanged
(``SWARM_TEST_AGENTS_PER_PROCESS=3 pytest tests/agent/test_e2e_swarm.py``). UAVs a test kills
or treats alone (``alone``) keep a process of their own either way. Each process logs to a file in the directory the caller gives (the e2e tests use
/tmp/agent-e2e-*/, kept after the run for a failure's diagnosis). The test talks to the swarm through a real ``SwarmBus`` client and waits on
conditions over the states it receives (a threading.Condition notified by the bus callback).
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import deque
from pathlib import Path

import numpy as np

from agent.bus.payloads import FlightSetting, OriginSetting, UavState, UavStats
from agent.bus.session import SwarmBus
from tests import processes

HOME = (-35.363261, 149.165230, 584.0)  # ArduPilot SITL's field; simvehicle lines up east of it
READY_TIMEOUT_S = 120.0  # the machine may be loaded: generous
AGENTS_PER_PROCESS_ENV = "SWARM_TEST_AGENTS_PER_PROCESS"


def agents_per_process_default() -> int:
    """SWARM_TEST_AGENTS_PER_PROCESS, else 1 (one agent per process)."""
    text = os.environ.get(AGENTS_PER_PROCESS_ENV, "").strip() or "1"
    if not text.isdigit() or int(text) < 1:
        raise ValueError(f"{AGENTS_PER_PROCESS_ENV}={text!r}: expected a whole number >= 1")
    return int(text)


def cohost_groups(ids, per_process: int, alone=()) -> list[tuple[int, ...]]:
    """The UAVs of each agent process: ``ids`` in order, ``per_process`` at a time, each of
    ``alone`` in a process of its own."""
    shared = [i for i in sorted(ids) if i not in alone]
    groups = [tuple(shared[k:k + per_process]) for k in range(0, len(shared), per_process)]
    return sorted(groups + [(i,) for i in sorted(ids) if i in alone])


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _bin(name: str) -> str:
    return str(Path(sys.executable).with_name(name))


def _read_ready(proc: subprocess.Popen, pattern: str, count: int, timeout_s: float,
                what: str) -> list[re.Match]:
    """Lines matching ``pattern`` from proc's stdout (a reader thread, so a hung process
    cannot block the test beyond ``timeout_s``)."""
    found: list[re.Match] = []
    done = threading.Event()

    def reader() -> None:
        for line in proc.stdout:
            m = re.search(pattern, line)
            if m:
                found.append(m)
                if len(found) >= count:
                    break
        done.set()

    threading.Thread(target=reader, daemon=True).start()
    if not done.wait(timeout_s) or len(found) < count:
        raise AssertionError(f"{what} did not get ready within {timeout_s} s (rc={proc.poll()})")
    return found


class Swarm:
    """N simulated vehicles (one simvehicle process) with one swarm-agent each."""

    def __init__(self, n: int, tmp_path: Path, *, speedup: float, autopilot: str = "ardupilot",
                 name: str = "e2e", agents_per_process: int | None = None, alone=()) -> None:
        self.n = n
        self.agents_per_process = agents_per_process or agents_per_process_default()
        self.alone = set(alone)
        self.groups: list[tuple[int, ...]] = []  # the UAVs of each agent process
        self.speedup = speedup
        self.autopilot = autopilot
        self.name = name
        self.logs = tmp_path
        self.endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
        self.origin = HOME
        self.urls: dict[int, str] = {}
        self.agents: dict[int, subprocess.Popen] = {}  # each UAV's agent process (shared when co-hosted)
        self._procs: list[subprocess.Popen] = []
        self.router: subprocess.Popen | None = None
        self.vehicles: subprocess.Popen | None = None
        self.bus: SwarmBus | None = None
        self._cond = threading.Condition()
        self.latest: dict[int, UavState] = {}  # newest state in the swarm frame, per UAV
        self.reported: dict[int, UavState] = {}  # newest state of any kind (before an origin too)
        self.stats: dict[int, UavStats] = {}
        self.history: deque[tuple[float, UavState]] = deque(maxlen=200_000)

    # --- processes -------------------------------------------------------------------

    def _spawn(self, argv: list[str], log_name: str, env: dict[str, str] | None = None) -> subprocess.Popen:
        err = open(self.logs / log_name, "a")
        proc = processes.popen(argv, stdout=subprocess.PIPE, stderr=err, text=True,
                               env={**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})})
        err.close()
        self._procs.append(proc)
        return proc

    def start(self, agent_env: dict[int, dict[str, str]] | None = None) -> "Swarm":
        """``agent_env``: more environment for some agents, by UAV id."""
        self.router = self._spawn([_bin("groundstation"), "router", "--listen", self.endpoint], "router.log")
        _read_ready(self.router, r"^router ready on ", 1, READY_TIMEOUT_S, "router")
        home = ",".join(repr(c) for c in self.origin)
        self.vehicles = self._spawn(
            [_bin("simvehicle"), "--count", str(self.n), "--listen", "udpin://127.0.0.1:0",
             f"--home={home}", "--speedup", str(self.speedup), "--autopilot", self.autopilot,
             "--seed", "1"], "simvehicle.log")
        for m in _read_ready(self.vehicles, r"sysid=(\d+) url=(\S+)", self.n, READY_TIMEOUT_S, "simvehicle"):
            self.urls[int(m.group(1))] = m.group(2)
        self.bus = SwarmBus(self.endpoint, self.name).open()
        self.bus.on_states(self._on_state)
        self.bus.on_stats(self._on_stats)
        # an agent with an environment of its own (a skewed clock) needs a process of its own
        self.groups = cohost_groups(self.urls, self.agents_per_process, self.alone | set(agent_env or ()))
        for group in self.groups:
            self.start_agent(group[0], wait=False, env=(agent_env or {}).get(group[0]))
        for group in self.groups:
            self.wait_agent_ready(group[0])
        return self

    def group_of(self, uav_id: int) -> tuple[int, ...]:
        """The UAVs whose agents share ``uav_id``'s process (itself alone unless co-hosted)."""
        return next((g for g in self.groups if uav_id in g), (uav_id,))

    def start_agent(self, uav_id: int, *, wait: bool = True,
                    env: dict[str, str] | None = None) -> subprocess.Popen:
        """The process of ``uav_id``'s agent (and of those co-hosted with it). ``env``: more
        environment for it (a skewed clock, say)."""
        group = self.group_of(uav_id)
        which = ["--id", str(uav_id)] if len(group) == 1 else ["--ids", ",".join(map(str, group))]
        vehicles = [arg for i in group for arg in ("--vehicle", self.urls[i])]
        proc = self._spawn(
            [_bin("swarm-agent"), *which, *vehicles,
             "--zenoh", self.endpoint, "--swarm", self.name, "--speedup", str(self.speedup),
             *(["--all-states"] if os.environ.get("SWARM_TEST_ALL_STATES") == "1" else [])],
            f"agent-{'-'.join(map(str, group))}.log", env)
        for i in group:
            self.agents[i] = proc
        if wait:
            self.wait_agent_ready(uav_id)
        return proc

    def wait_agent_ready(self, uav_id: int) -> None:
        """Until the process of ``uav_id``'s agent printed every one of its UAVs' ready lines."""
        group = self.group_of(uav_id)
        found = _read_ready(self.agents[uav_id], r"swarm-agent (\d+) ready", len(group),
                            READY_TIMEOUT_S, f"agent(s) {group}")
        assert [int(m.group(1)) for m in found] == list(group), found

    def kill_agent(self, uav_id: int, sig: int = signal.SIGKILL) -> int:
        """Signal the process of ``uav_id``'s agent (co-hosted ones go with it); its exit code."""
        proc = self.agents[uav_id]
        proc.send_signal(sig)
        return proc.wait(timeout=30)

    def agent_processes(self) -> list[subprocess.Popen]:
        """Every agent process, each once."""
        return list({id(p): p for p in self.agents.values()}.values())

    def stop(self) -> None:
        for proc in self.agent_processes():
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for proc in self.agent_processes():
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        if self.bus is not None:
            self.bus.close()
        for proc in (self.vehicles, self.router):
            if proc is not None:
                processes.stop(proc)
        for proc in self._procs:
            if proc.stdout is not None:
                proc.stdout.close()

    def agent_log(self, uav_id: int) -> str:
        """The log of ``uav_id``'s agent process (shared with its co-hosted agents)."""
        return (self.logs / f"agent-{'-'.join(map(str, self.group_of(uav_id)))}.log").read_text()

    # --- bus side --------------------------------------------------------------------

    def _on_state(self, state: UavState, recv_s: float) -> None:
        with self._cond:
            self.reported[state.id] = state
            if state.pos_ned_m is not None:  # what the flight tests measure: the swarm frame
                self.latest[state.id] = state
                self.history.append((recv_s, state))
            self._cond.notify_all()

    def _on_stats(self, stats: UavStats, _recv_s: float) -> None:
        with self._cond:
            self.stats[stats.id] = stats
            self._cond.notify_all()

    def publish(self, obj) -> None:
        self.bus.publish(obj)

    def set_origin(self) -> None:
        lat, lon, alt = self.origin
        self.publish(OriginSetting(lat_deg=lat, lon_deg=lon, alt_m=alt))

    def take_off_and_start(self, alt_m: float = 10.0) -> None:
        """Every UAV up to ``alt_m`` and hovering, then flying formation."""
        self.publish(FlightSetting(action="takeoff", alt_m=alt_m))
        self.wait_for(lambda st, _: len(st) == self.n and all(s.mode == "hold" for s in st.values()),
                      120, "every UAV hovering")
        self.publish(FlightSetting(action="start"))
        self.wait_for(lambda st, _: len(st) == self.n and all(s.mode in ("formation", "avoid")
                                                              for s in st.values()), 30, "formation flight")

    def groundstation(self, *argv: str, timeout_s: float = 180.0) -> subprocess.CompletedProcess:
        """The installed `groundstation` command, aimed at this swarm's bus."""
        return subprocess.run([processes.console_script("groundstation"), *argv, "--zenoh", self.endpoint,
                               "--swarm", self.name], capture_output=True, text=True, timeout=timeout_s)

    def wait_for(self, predicate, timeout_s: float, what: str, *, reported: bool = False):
        """Wait until ``predicate(latest_states, stats)`` is truthy; return its value.
        ``reported``: over every UAV's newest state, with or without a swarm-frame position."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                value = predicate(dict(self.reported if reported else self.latest), dict(self.stats))
                if value:
                    return value
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    summary = {i: (s.mode, s.flight_mode,
                                   None if s.pos_ned_m is None else np.round(s.pos_ned_m, 1).tolist())
                               for i, s in sorted(self.reported.items())}
                    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}; "
                                         f"latest states: {summary}")
                self._cond.wait(min(remaining, 0.5))

    def positions(self, ids=None, dim: int = 2) -> np.ndarray:
        ids = sorted(self.latest) if ids is None else ids
        with self._cond:
            return np.array([self.latest[i].pos_ned_m[:dim] for i in ids])

    def velocities(self, ids=None, dim: int = 2) -> np.ndarray:
        ids = sorted(self.latest) if ids is None else ids
        with self._cond:
            return np.array([self.latest[i].vel_ned_mps[:dim] for i in ids])

    def history_since(self, t0_s: float) -> list[tuple[float, UavState]]:
        with self._cond:
            return [(t, s) for t, s in self.history if t >= t0_s]
