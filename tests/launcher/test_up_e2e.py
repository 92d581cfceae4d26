"""`groundstation up` end to end with real processes: the demo's claims, Ctrl-C, SIGTERM,
SIGKILL, and a demo under 30 % link loss with an agent SIGKILLed mid-flight. Processes are
checked by the PIDs the launcher recorded (processes.json) or /proc lists as its children,
never by name; ports are free loopback ones."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
from pathlib import Path

import pytest

from tests.launcher.proctools import (
    children_of, kill_leftovers, pid_gone, still_running, tcp_port_free, thread_nice_values,
    udp_port_free, wait_until,
)
from groundstation.swarmspec import OBSERVER_NICE
from tests.agent.swarm_harness import agents_per_process_default
from tests.processes import burst, popen, stop

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(400)]

SPEEDUP = "2"  # at 3 a loaded 2-core machine stales the neighbours' states by a second of flight
UP = (sys.executable, "-m", "groundstation.cli", "up")
# SWARM_TEST_AGENTS_PER_PROCESS=K flies the demos with the agents co-hosted K to a process
PER_PROCESS = agents_per_process_default()


class Up:
    """A running `groundstation up`, its stdout and stderr lines collected as they come (each
    pipe has its own reader thread, and only it reads the pipe). The children it is seen
    with (``children()``) are remembered, so that ``close()`` can make sure none is left."""

    def __init__(self, tmp_path: Path, *args: str):
        self.runs = tmp_path / "runs"
        self.proc = popen([*UP, "--free-ports", "--runs-dir", str(self.runs), *args],
                          stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.seen: dict[int, int] = {}  # children seen: PID -> start time
        self.lines: list[str] = []
        self.out_lines: list[str] = []
        self._cond = threading.Condition()
        self._readers = [threading.Thread(target=self._read, args=(stream, into), daemon=True)
                         for stream, into in ((self.proc.stderr, self.lines), (self.proc.stdout, self.out_lines))]
        for reader in self._readers:
            reader.start()

    def _read(self, stream, into: list[str]):
        for line in stream:
            with self._cond:
                into.append(line)
                self._cond.notify_all()
        with self._cond:
            self._cond.notify_all()

    def wait_exit(self, timeout_s: float) -> str:
        """Wait for `up` to end and both pipes to reach their end; its stdout."""
        self.proc.wait(timeout=timeout_s)
        for reader in self._readers:
            reader.join(timeout_s)
        return "".join(self.out_lines)

    def wait_line(self, text: str, timeout_s: float) -> bool:
        with self._cond:
            return self._cond.wait_for(
                lambda: any(text in line for line in self.lines) or self.proc.poll() is not None,
                timeout_s) and any(text in line for line in self.lines)

    @property
    def run_dir(self) -> Path:
        (run_dir,) = self.runs.iterdir()
        return run_dir

    def processes(self) -> list[dict]:
        self.children()
        return json.loads((self.run_dir / "processes.json").read_text())

    def stderr(self) -> str:
        return "".join(self.lines[-60:])

    def children(self) -> dict[int, int]:
        """`up`'s running children now (PID -> start time), from /proc; remembered."""
        found = children_of(self.proc.pid) if self.proc.poll() is None else {}
        self.seen.update(found)
        return found

    def close(self):
        """Stop `up` (SIGTERM: it stops its children; SIGKILL if it hangs), then SIGKILL any
        child it was seen with that outlived it, whatever the test did or failed to do."""
        self.children()
        stop(self.proc, signal.SIGTERM, timeout_s=30)
        left = kill_leftovers(self.seen, timeout_s=15)
        for reader in self._readers:
            reader.join(30)  # the pipes end with the process; closing one under its reader would raise there
        self.proc.stdout.close()
        self.proc.stderr.close()
        assert not left, f"children of `up` outlived it: {left}\n{self.stderr()}"


def ports_of(processes: list[dict]) -> tuple[list[int], list[int]]:
    """(UDP vehicle ports, TCP Zenoh ports) from the recorded command lines."""
    udp, tcp = [], []
    for p in processes:
        argv = p["argv"]
        # "--listen URL", or "--listen=URL" once per vehicle of one simvehicle process
        values = [b for a, b in zip(argv, argv[1:]) if a == "--listen"]
        values += [a.split("=", 1)[1] for a in argv if a.startswith("--listen=")]
        for value in values:
            port = int(value.rsplit(":", 1)[1])
            (tcp if value.startswith("tcp/") or p["name"] == "web" else udp).append(port)
    return udp, tcp


def hosted_ids(argv: list[str]) -> tuple[int, ...]:
    """The UAVs an agent process hosts, from its command line (--id I or --ids LIST)."""
    from agent.command_line import parse_uav_ids

    flag = "--id" if "--id" in argv else "--ids"
    return parse_uav_ids(argv[argv.index(flag) + 1])


def assert_all_gone(processes: list[dict]):
    pids = [p["pid"] for p in processes]
    assert wait_until(lambda: all(pid_gone(pid) for pid in pids), timeout_s=10), \
        [p["name"] for p in processes if not pid_gone(p["pid"])]
    udp, tcp = ports_of(processes)
    assert udp and tcp
    assert all(udp_port_free(p) for p in udp) and all(tcp_port_free(p) for p in tcp)


def fly(tmp_path, *extra, during=None) -> tuple[dict, Up]:
    up = Up(tmp_path, "--vehicles", "11", "--scenario", "demo", "--json", "--speedup", SPEEDUP,
            "--agents-per-process", str(PER_PROCESS), *extra)
    try:
        if during is not None:
            during(up)
        out = up.wait_exit(timeout_s=360)
        summary_lines = [line for line in out.splitlines() if line.startswith("{")]
        assert summary_lines, f"no summary (exit {up.proc.returncode}):\n{up.stderr()}"
        summary = json.loads(summary_lines[-1])
        assert up.proc.returncode == 0, f"exit {up.proc.returncode}: {summary}\n{up.stderr()}"
        return summary, up
    finally:
        up.close()


def test_demo_meets_its_claims(kept_on_failure):
    summary, up = fly(kept_on_failure)
    assert summary["vehicles"] == 11 and Path(summary["run_dir"]) == up.run_dir.resolve()
    assert summary["formed"] and summary["formation_time_s"] > 0
    # the intruder came close enough for UAVs to switch to avoidance, and hit nobody
    assert summary["intruder_avoided"] and summary["uavs_that_avoided"]
    assert summary["min_intruder_distance_m"] >= summary["collision_distance_m"]
    assert summary["reformed"] and summary["reform_time_s"] is not None
    assert summary["landed"]
    assert summary["collisions"] == 0
    assert summary["min_separation_m"] >= summary["collision_distance_m"]
    assert summary["link_loss"]["configured_p"] == 0.0
    # how the agents kept time, from their own stats: the demo's sigma 0.5 s at speedup 2,
    # stepped synchronously (summary["ok"] says so too): every state used in step k is of
    # slot k, and was used at t_k + delta plus scheduling jitter
    timing = summary["agent_timing"]
    assert timing["period_s"] == 0.25 and timing["delta_s"] == pytest.approx(0.1)
    assert timing["synchronous"], timing["not_synchronous"]
    assert timing["delta_s"] <= timing["worst_age_p99_s"]
    assert 0 < timing["worst_loop_latency_p99_ms"]
    assert summary["ok"]
    # what the run folder holds: logs of every process, the recording, figures
    processes = up.processes()
    names = {p["name"] for p in processes}
    # every vehicle in one simvehicle process (up's default), on a port of its own
    assert {"router", "recorder", "vehicles"} <= names
    assert sorted(i for p in processes if p["name"].startswith("agent") for i in hosted_ids(p["argv"])) \
        == list(range(1, 12))
    assert sum(p["name"].startswith("agent") for p in processes) == -(-11 // PER_PROCESS)
    assert not any(name.startswith("vehicle-") for name in names)
    assert len(set(ports_of([p for p in processes if p["name"] == "vehicles"])[0])) == 11
    assert all((up.run_dir / p["log"]).stat().st_size > 0 for p in processes)
    assert sorted(p.name for p in (up.run_dir / "recording").glob("uav-*.tlog")) == sorted(
        f"uav-{i}.tlog" for i in range(1, 12))
    assert summary["figures"] and all(Path(f).stat().st_size > 0 for f in summary["figures"])
    assert json.loads((up.run_dir / "summary.json").read_text()) == summary
    assert_all_gone(processes)


@pytest.mark.signals
def test_ctrl_c_stops_everything(tmp_path):
    up = Up(tmp_path, "--vehicles", "3", "--speedup", "2")
    try:
        assert up.wait_line("swarm up", timeout_s=120), up.stderr()
        processes = up.processes()
        assert len(processes) == 1 + 1 + 3 + 1 + 1  # router, the vehicles' process, agents, recorder, web view
        assert any(line.startswith("web view http://127.0.0.1:") for line in up.lines), up.stderr()
        assert all(not pid_gone(p["pid"]) for p in processes)
        # the observers yield the CPU to the control loops, every thread of them
        own = os.nice(0)
        assert {p["name"]: thread_nice_values(p["pid"]) for p in processes} == {
            p["name"]: {min(own + OBSERVER_NICE, 19)} if p["name"] in ("recorder", "web") else {own}
            for p in processes}
        up.proc.send_signal(signal.SIGINT)
        up.proc.wait(timeout=15)
        assert up.proc.returncode == 130
        assert_all_gone(processes)
    finally:
        up.close()


@pytest.mark.signals
def test_a_burst_of_signals_stops_it_once(tmp_path):
    # a terminal's Ctrl-C to the process group, a supervisor's SIGTERM, an impatient operator:
    # `up` stops once (the first signal's code), its clean-up whole, and says so
    up = Up(tmp_path, "--vehicles", "2")
    try:
        assert up.wait_line("swarm up", timeout_s=120), up.stderr()
        processes = up.processes()
        burst(up.proc)
        up.proc.wait(timeout=60)
        assert up.proc.returncode == 130, up.stderr()
        up.wait_exit(timeout_s=30)
        assert any(line == f"{len(processes)} processes stopped\n" for line in up.lines), \
            up.stderr()
        assert "Traceback" not in "".join(up.lines), up.stderr()
        assert_all_gone(processes)
    finally:
        up.close()


def test_sigterm_stops_everything(tmp_path):
    # a process per vehicle here (what a test that kills one vehicle needs): stopped all the same
    up = Up(tmp_path, "--vehicles", "2", "--vehicle-processes", "per-uav")
    try:
        assert up.wait_line("swarm up", timeout_s=120), up.stderr()
        processes = up.processes()
        assert {"vehicle-1", "vehicle-2"} <= {p["name"] for p in processes}
        up.proc.send_signal(signal.SIGTERM)
        up.proc.wait(timeout=15)
        assert up.proc.returncode == 143
        assert_all_gone(processes)
    finally:
        up.close()


def test_sigkilled_up_leaves_no_child_behind(tmp_path):
    # no clean-up by `up` itself: its children end by PR_SET_PDEATHSIG
    up = Up(tmp_path, "--vehicles", "2", "--no-web")
    try:
        assert up.wait_line("swarm up", timeout_s=120), up.stderr()
        listed = {p["pid"] for p in up.processes()}
        children = up.children()
        assert len(listed) == 1 + 1 + 2 + 1 and listed <= set(children), (listed, children)
        assert "web" not in {p["name"] for p in up.processes()}  # --no-web
        up.proc.kill()
        assert up.proc.wait(timeout=15) == -signal.SIGKILL
        assert wait_until(lambda: not still_running(children), timeout_s=30), \
            still_running(children)
    finally:
        up.close()


def test_link_loss_and_a_killed_agent(kept_on_failure):
    killed = {}

    def kill_an_agent_once_formed(up: Up):
        assert up.wait_line("phase hover started", timeout_s=300), up.stderr()
        agent = next(p for p in up.processes()
                     if p["name"].startswith("agent") and 4 in hosted_ids(p["argv"]))
        os.kill(agent["pid"], signal.SIGKILL)  # and the agents co-hosted with UAV 4's, if any
        killed.update(pid=agent["pid"], name=agent["name"])

    summary, up = fly(kept_on_failure, "--link-loss", "0.3", during=kill_an_agent_once_formed)
    assert summary["restarts"] == {killed["name"]: 1}
    assert summary["link_loss"]["configured_p"] == 0.3
    assert 0.2 < summary["link_loss"]["measured_p"] < 0.4
    assert summary["formed"] and summary["reformed"] and summary["collisions"] == 0
    assert summary["landed"] and summary["ok"]
    assert pid_gone(killed["pid"])
    assert_all_gone(up.processes())
