"""Benchmark: the whole native stack (`groundstation up`) flying at 10 Hz control.

For each swarm size this starts the real launcher, ``groundstation up --vehicles N
--free-ports --duration S`` (router, the N vehicles in one simvehicle process, N agents, the
recorder, and `up` itself),
sets the formation gains for sigma = 0.1 s (``groundstation check --topology ring --sigma 0.1
--gains auto`` designs them, ``groundstation gains set`` sends them), takes the swarm off, starts
formation flight, and then measures over a window:

- CPU: user + system time of every process of the stack (from /proc/PID/stat, `up` and all
  its descendants), as % of one core over the window, summed, per UAV, and per process kind;
- memory: VmRSS (/proc/PID/status) and PSS (/proc/PID/smaps_rollup; shared library pages split
  between the processes that map them, so PSS sums honestly where RSS double-counts);
- control deadlines: each agent's UavStats (steps, missed_deadlines) read from the bus at both
  ends of the window; a swarm flies in real time when no agent missed a deadline in it;
- the recording: the states the recorder logged in the window against those published (each
  agent's seq counts the states it put), as the recorder and web view run below the control
  loops' priority (groundstation.swarmspec.OBSERVER_NICE) and must still keep up;
- start-up: from starting `up` to its "swarm up: all N UAVs reporting" line, and the two figures
  `up` prints itself ("N processes started in X s", "... reporting X s after the bus opened").

    python bench/bench_stack.py [--window 25] [--sizes 25,50,100] [--keep-going]
                                [--agents-per-process K] [--all-states]

``--agents-per-process K`` has `up` co-host K UAVs' agents in each agent process (one event
loop and one Zenoh session for the K); the figures then also give the agents' CPU and memory
per UAV, to set against K = 1 (a process per agent, the default). The states each agent was
handed per control step (UavStats.states_heard: those its own interest wants, agent.interest)
show what the interest cuts; ``--all-states`` has every agent take every UAV's, to compare.

11 UAVs are measured first (the full figures); then the sizes in ``--sizes``, in order, stopping
after the first size that fails or misses over 5 % of its deadlines (a larger swarm on the same
machine cannot do better) unless ``--keep-going``. The 1-minute load average is printed next to
every figure: on this shared 2-core machine the figures say as much about the other processes as
about the stack. The deadline counts span the agents' 1 Hz stats stamps nearest the CPU window's
ends, so their span is the window give or take a second.
Prints figures and one JSON line; asserts nothing. Loopback only; every process it starts (each
`up`, and the short `groundstation` commands) is stopped by its own handle.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agent.bus.payloads import FlightSetting, UavStats  # noqa: E402
from agent.bus.session import SwarmBus  # noqa: E402
from groundstation.record import SWARM_LOG  # noqa: E402
from groundstation.swarmspec import program_path  # noqa: E402

SIGMA_S = 0.1
ALT_M = 10.0
TICK_S = os.sysconf("SC_CLK_TCK")
UP_GRACE_S = 60.0  # `up` stops its children within a few seconds; 100 of them take longer
COMMAND_TIMEOUT_S = 180.0  # a Python CLI start-up alone takes tens of seconds at load 50+
# A size that misses more deadlines than this (or fails) ends the escalation: a larger swarm on
# the same machine misses more. Below it, misses may be the other engineers' load spikes.
OVERWHELMED_FRACTION = 0.05

STARTED_RE = re.compile(r"^(\d+) processes started in ([\d.]+) s")
REPORTING_RE = re.compile(r"^swarm up: all (\d+) UAVs reporting ([\d.]+) s after the bus opened")
RUN_DIR_RE = re.compile(r"^run folder (.+)$")


def load1() -> float:
    return os.getloadavg()[0]


# --- /proc ---------------------------------------------------------------------------------

def cpu_s(pid: int) -> float | None:
    """utime + stime of a process (all its threads), or None once it is gone."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / TICK_S


def _kb(path: str, key: str) -> int | None:
    try:
        for line in Path(path).read_text().splitlines():
            if line.startswith(key):
                return int(line.split()[1])
    except OSError:
        pass
    return None


def rss_kb(pid: int) -> int | None:
    return _kb(f"/proc/{pid}/status", "VmRSS:")


def pss_kb(pid: int) -> int | None:
    return _kb(f"/proc/{pid}/smaps_rollup", "Pss:")


def descendants(root: int) -> set[int]:
    """``root`` and every process below it (by parent pid), as /proc shows them now."""
    children: dict[int, list[int]] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        children.setdefault(ppid, []).append(int(entry.name))
    out, todo = set(), [root]
    while todo:
        pid = todo.pop()
        if pid not in out:
            out.add(pid)
            todo.extend(children.get(pid, ()))
    return out


# --- the `up` process ----------------------------------------------------------------------

class UpRun:
    """One `groundstation up`, its stderr lines watched (with their arrival times)."""

    def __init__(self, n: int, runs_dir: Path, duration_s: float, ready_timeout_s: float,
                 agents_per_process: int, all_states: bool):
        self.n = n
        self.lines: list[str] = []
        self.started_s = time.monotonic()
        self.load_at_start = load1()
        self.popen = subprocess.Popen(
            [program_path("groundstation"), "up", "--vehicles", str(n), "--free-ports",
             "--duration", f"{duration_s:g}", "--runs-dir", str(runs_dir),
             "--ready-timeout", f"{ready_timeout_s:g}",
             "--agents-per-process", str(min(agents_per_process, n)),
             *(["--all-states"] if all_states else [])],
            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
            text=True)
        self.run_dir: Path | None = None
        self.processes_started: tuple[int, float] | None = None  # (count, s) as up printed
        self.bus_to_reporting_s: float | None = None             # as up printed
        self.reporting_at_s: float | None = None                 # our clock, from Popen
        self.reporting = threading.Event()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.popen.stderr is not None
        for line in self.popen.stderr:
            now = time.monotonic()
            line = line.rstrip("\n")
            self.lines.append(line)
            if m := RUN_DIR_RE.match(line):
                self.run_dir = Path(m.group(1))
            elif m := STARTED_RE.match(line):
                self.processes_started = (int(m.group(1)), float(m.group(2)))
            elif m := REPORTING_RE.match(line):
                self.bus_to_reporting_s = float(m.group(2))
                self.reporting_at_s = now - self.started_s
                self.reporting.set()
        self.reporting.set()  # up ended: nobody waits for a line that cannot come

    def wait_reporting(self, timeout_s: float) -> None:
        if not self.reporting.wait(timeout_s) or self.reporting_at_s is None:
            raise BenchError(f"up for {self.n} UAVs: no 'swarm up' line within {timeout_s:.0f} s "
                             f"(exit code {self.popen.poll()}); its stderr ends:\n"
                             + "\n".join(self.lines[-15:]))

    def manifest(self) -> list[dict]:
        assert self.run_dir is not None
        return json.loads((self.run_dir / "processes.json").read_text())

    def zenoh_endpoint(self) -> str:
        """What up's agents were given as --zenoh (clients of up's router)."""
        for row in self.manifest():
            if row["name"].startswith("agent"):  # agent-I, or agents-A-B co-hosted
                argv = row["argv"]
                return argv[argv.index("--zenoh") + 1]
        raise BenchError("processes.json lists no agent")

    def kinds(self) -> dict[int, str]:
        """pid -> process kind (router, vehicle, agent, recorder; up itself is 'up')."""
        kinds = {self.popen.pid: "up"}
        for row in self.manifest():
            kind = row["name"].split("-")[0]
            kinds[row["pid"]] = "agent" if kind == "agents" else kind
        return kinds

    def stop(self) -> int:
        if self.popen.poll() is None:
            self.popen.terminate()  # up's SIGTERM handler stops every child it started
            try:
                self.popen.wait(UP_GRACE_S)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait()
        self._reader.join(5.0)
        return self.popen.returncode


class BenchError(RuntimeError):
    pass


def groundstation(*args: str) -> str:
    """Run one short `groundstation` command; its stdout (it fails loudly)."""
    done = subprocess.run([program_path("groundstation"), *args], capture_output=True, text=True,
                          timeout=COMMAND_TIMEOUT_S, stdin=subprocess.DEVNULL)
    if done.returncode != 0:
        raise BenchError(f"groundstation {' '.join(args)} exited {done.returncode}:\n"
                         f"{done.stdout[-1500:]}{done.stderr[-1500:]}")
    return done.stdout


def designed_gains(n: int) -> tuple[float, float, float]:
    out = json.loads(groundstation("check", "--vehicles", str(n), "--topology", "ring",
                                   "--sigma", f"{SIGMA_S:g}", "--gains", "auto", "--json"))
    if not out["stable"]:
        raise BenchError(f"no stable gains for {n} UAVs in a ring at sigma {SIGMA_S} s")
    return out["k1"], out["k2"], out["spectral_radius"]


# --- the bus -------------------------------------------------------------------------------

class Latest:
    """The newest payload of each UAV, with a condition to wait on."""

    def __init__(self) -> None:
        self.by_id: dict[int, object] = {}
        self.cond = threading.Condition()

    def __call__(self, obj, _recv_s: float) -> None:
        with self.cond:
            self.by_id[obj.id] = obj
            self.cond.notify_all()

    def wait(self, pred, timeout_s: float) -> bool:
        with self.cond:
            return self.cond.wait_for(lambda: pred(self.by_id), timeout_s)

    def snapshot(self) -> dict:
        with self.cond:
            return dict(self.by_id)


def fly(endpoint: str, n: int, takeoff_timeout_s: float, start_timeout_s: float) -> dict:
    """Take off and start formation flight; how many UAVs got there, and how long it took.

    The flight settings go out on this process's own bus (a `groundstation takeoff` process
    would spend most of a loaded machine's minute importing): what the CLI sends, without its
    wait for acks; the UAVs' states say when they got there. States come at every control
    period from every agent, so their bus is closed before the measuring window. A swarm that
    is not all up in time is measured anyway, with how many of its UAVs fly.
    """
    ids = range(1, n + 1)
    states = Latest()
    out = {}
    with SwarmBus(endpoint) as bus:
        bus.on_states(states)
        t0 = time.monotonic()
        bus.publish(FlightSetting(action="takeoff", alt_m=ALT_M))
        took_off = states.wait(
            lambda s: all(i in s and s[i].armed and s[i].mode == "hold" for i in ids),
            takeoff_timeout_s)
        out["takeoff_s"] = round(time.monotonic() - t0, 1) if took_off else None
        t0 = time.monotonic()
        bus.publish(FlightSetting(action="start"))
        started = states.wait(
            lambda s: all(i in s and s[i].mode in ("formation", "avoid") for i in ids),
            start_timeout_s)
        out["start_s"] = round(time.monotonic() - t0, 1) if started else None
        out["flying"] = sum(1 for s in states.snapshot().values()
                            if s.mode in ("formation", "avoid"))
    return out


# --- one size ------------------------------------------------------------------------------

@dataclass
class Result:
    n: int
    figures: dict = field(default_factory=dict)
    error: str | None = None

    @property
    def real_time(self) -> bool:
        return self.error is None and self.figures.get("missed_deadlines") == 0 \
            and self.figures.get("agents_with_stats") == self.n

    @property
    def overwhelmed(self) -> bool:
        """Clearly beyond the machine: it failed, or missed over OVERWHELMED_FRACTION."""
        return self.error is not None or (self.figures.get("missed_fraction") or 0.0) \
            > OVERWHELMED_FRACTION


def measure(n: int, window_s: float, runs_dir: Path, agents_per_process: int,
            all_states: bool) -> Result:
    result = Result(n)
    f = result.figures
    f["agents_per_process"] = min(agents_per_process, n)
    f["all_states"] = all_states
    ready_timeout_s = 60.0 + 2.0 * n  # a loaded machine starts 2n+2 Python processes slowly
    up = UpRun(n, runs_dir, duration_s=ready_timeout_s + 600.0, ready_timeout_s=ready_timeout_s,
               agents_per_process=agents_per_process, all_states=all_states)
    try:
        up.wait_reporting(4 * ready_timeout_s + 60.0)
        f["load_at_up_start"] = round(up.load_at_start, 1)
        f["up_to_reporting_s"] = round(up.reporting_at_s, 1)
        f["processes_started"], f["processes_started_in_s"] = up.processes_started
        f["bus_open_to_reporting_s"] = up.bus_to_reporting_s
        f["load_at_reporting"] = round(load1(), 1)
        endpoint = up.zenoh_endpoint()
        k1, k2, radius = designed_gains(n)
        f["gains"] = {"k1": round(k1, 4), "k2": round(k2, 4), "spectral_radius": round(radius, 5)}
        with SwarmBus(endpoint) as bus:
            stats = Latest()
            bus.on_stats(stats)
            groundstation("gains", "set", f"{k1!r},{k2!r}", "--sigma", f"{SIGMA_S:g}",
                          "--zenoh", endpoint, "--timeout", "60")
            f["takeoff_bound_s"], f["start_bound_s"] = 60.0 + n, 30.0 + n / 2
            f.update(fly(endpoint, n, f["takeoff_bound_s"], f["start_bound_s"]))

            ids = range(1, n + 1)
            at_rate = lambda s: all(i in s and abs(s[i].period_s - SIGMA_S) < 1e-9 for i in ids)
            if not stats.wait(at_rate, 30.0):
                raise BenchError("not every agent reports period_s = 0.1 s in its stats")
            # the window: every process of the stack, CPU at both ends, stats at both ends
            pids = descendants(up.popen.pid)
            kinds = up.kinds()
            own0 = cpu_s(os.getpid())
            c0 = {p: cpu_s(p) for p in pids}
            s0 = stats.snapshot()
            t0, load0, t0_wall = time.monotonic(), load1(), time.time()
            time.sleep(window_s)  # the measuring window itself: a benchmark, not a test
            c1 = {p: cpu_s(p) for p in pids}
            wall_s = time.monotonic() - t0
            t1_wall = time.time()
            own1 = cpu_s(os.getpid())
            load_end = load1()
            mem = {p: (rss_kb(p), pss_kb(p)) for p in pids}
            after = time.time()
            stats.wait(lambda s: all(i in s and s[i].stamp_s > after for i in ids), 10.0)
            s1 = stats.snapshot()
        f.update(window(n, pids, kinds, c0, c1, mem, wall_s, s0, s1))
        f["recorded_states"], f["published_states"] = recorded_states(
            up.run_dir / "recording" / SWARM_LOG, t0_wall, t1_wall)
        f["window_s"] = round(wall_s, 1)
        f["load_window_start"], f["load_window_end"] = round(load0, 1), round(load_end, 1)
        f["bench_process_cpu_pct"] = round(100.0 * (own1 - own0) / wall_s, 1)
    except (BenchError, subprocess.TimeoutExpired, OSError, KeyError, ValueError) as exc:
        result.error = str(exc)
    finally:
        f["up_exit_code"] = up.stop()
    return result


def recorded_states(swarm_log: Path, t0_s: float, t1_s: float) -> tuple[int, int]:
    """(states the recorder logged that it received between t0_s and t1_s, states their
    senders published over the same seq ranges): each agent's seq counts every state it put,
    so a gap is one the recorder lost (starved, or shed by the bus)."""
    seqs: dict[int, list[int]] = {}
    with open(swarm_log, "rb") as log:
        for line in log:
            if b'"type":"state"' not in line:
                continue
            row = json.loads(line)
            if t0_s <= row["t"] <= t1_s:
                seqs.setdefault(row["payload"]["id"], []).append(row["payload"]["seq"])
    logged = sum(len(s) for s in seqs.values())
    return logged, sum(max(s) - min(s) + 1 for s in seqs.values())


def window(n, pids, kinds, c0, c1, mem, wall_s, s0, s1) -> dict:
    """The window's figures from the raw samples."""
    def kind_of(pid: int) -> str:
        return kinds.get(pid, "other (a child's child)")

    cpu_by_kind: dict[str, float] = {}
    rss_by_kind: dict[str, list[int]] = {}
    pss_by_kind: dict[str, int] = {}
    pss_total = rss_total = 0
    for pid in pids:
        kind = kind_of(pid)
        if c0.get(pid) is not None and c1.get(pid) is not None:
            cpu_by_kind[kind] = cpu_by_kind.get(kind, 0.0) + 100.0 * (c1[pid] - c0[pid]) / wall_s
        rss, pss = mem[pid]
        if rss is not None:
            rss_by_kind.setdefault(kind, []).append(rss)
            rss_total += rss
        pss_total += pss or 0
        pss_by_kind[kind] = pss_by_kind.get(kind, 0) + (pss or 0)
    cpu_total = sum(cpu_by_kind.values())
    steps = missed = 0
    rates = []
    heard = []  # states each agent was handed per step (its own interest, agent.interest)
    with_stats = 0
    for i in range(1, n + 1):
        a, b = s0.get(i), s1.get(i)
        if not (isinstance(a, UavStats) and isinstance(b, UavStats)) or b.stamp_s <= a.stamp_s:
            continue
        with_stats += 1
        steps += b.steps - a.steps
        missed += b.missed_deadlines - a.missed_deadlines
        rates.append((b.steps - a.steps) / (b.stamp_s - a.stamp_s))
        if b.steps > a.steps:
            heard.append((b.states_heard - a.states_heard) / (b.steps - a.steps))
    return {
        "processes": len(pids),
        "cpu_pct_total": round(cpu_total, 1),
        "cpu_pct_per_uav": round(cpu_total / n, 2),
        "cpu_pct_by_kind": {k: round(v, 1) for k, v in sorted(cpu_by_kind.items())},
        "rss_mb_total": round(rss_total / 1024, 1),
        "pss_mb_total": round(pss_total / 1024, 1),
        "rss_mb_by_kind": {k: {"count": len(v), "total": round(sum(v) / 1024, 1),
                               "per_process_median": round(statistics.median(v) / 1024, 1)}
                           for k, v in sorted(rss_by_kind.items())},
        # the agents' share alone, per UAV: what co-hosting them (--agents-per-process) changes
        "agent_cpu_pct_per_uav": round(cpu_by_kind.get("agent", 0.0) / n, 2),
        "agent_rss_mb_per_uav": round(sum(rss_by_kind.get("agent", [])) / 1024 / n, 1),
        "agent_pss_mb_per_uav": round(pss_by_kind.get("agent", 0) / 1024 / n, 1),
        "agents_with_stats": with_stats,
        "steps": steps,
        "missed_deadlines": missed,
        "missed_fraction": round(missed / (steps + missed), 4) if steps + missed else None,
        "step_rate_hz_min": round(min(rates), 2) if rates else None,
        "step_rate_hz_median": round(statistics.median(rates), 2) if rates else None,
        "states_per_step_median": round(statistics.median(heard), 1) if heard else None,
        "states_per_step_max": round(max(heard), 1) if heard else None,
    }


# --- printing --------------------------------------------------------------------------------

def print_full(r: Result) -> None:
    f = r.figures
    print(f"== {r.n} UAVs at {1 / SIGMA_S:g} Hz control ({f.get('agents_per_process', 1)} agents "
          "per process), formation flight "
          f"({f.get('flying', '?')}/{r.n} flying), {f.get('window_s', '?')} s window, "
          f"load average {f.get('load_window_start')} -> {f.get('load_window_end')} "
          f"on {os.cpu_count()} cores")
    if r.error:
        print(f"   FAILED: {r.error}")
    if "cpu_pct_total" in f:
        print(f"   CPU  {f['cpu_pct_total']:.1f} % of one core over {f['processes']} processes, "
              f"{f['cpu_pct_per_uav']:.2f} % per UAV")
        for kind, pct in f["cpu_pct_by_kind"].items():
            count = f["rss_mb_by_kind"].get(kind, {}).get("count", "?")
            each = f", {pct / count:.2f} % each" if isinstance(count, int) and count > 1 else ""
            print(f"        {kind:<10} {pct:6.1f} %  ({count} processes{each})")
        print(f"   Memory RSS {f['rss_mb_total']:.0f} MB summed (PSS {f['pss_mb_total']:.0f} MB: "
              f"shared pages counted once)")
        for kind, m in f["rss_mb_by_kind"].items():
            print(f"        {kind:<10} {m['total']:7.1f} MB  ({m['count']} x "
                  f"{m['per_process_median']:.1f} MB median)")
        print(f"   Agents per UAV: {f['agent_cpu_pct_per_uav']:.2f} % CPU, RSS {f['agent_rss_mb_per_uav']:.1f} MB, "
              f"PSS {f['agent_pss_mb_per_uav']:.1f} MB ({f['agents_per_process']} UAVs per agent process)")
        print(f"   Deadlines {f['missed_deadlines']} missed of {f['steps']} steps "
              f"({f['agents_with_stats']}/{r.n} agents' stats), step rate median "
              f"{f['step_rate_hz_median']} Hz, min {f['step_rate_hz_min']} Hz")
        print(f"   States an agent was handed per step: median {f['states_per_step_median']}, "
              f"max {f['states_per_step_max']} (of {r.n} UAVs' states a step; "
              f"{'every one' if f['all_states'] else 'those it needs'})")
        if f.get("published_states"):
            print(f"   Recorder logged {f['recorded_states']} of the {f['published_states']} states "
                  f"published in the window ({f['recorded_states'] / f['published_states']:.1%})")
        print(f"   (this bench process itself: {f['bench_process_cpu_pct']} % CPU, not counted)")
    if "up_to_reporting_s" in f:
        print(f"   Start-up {f['up_to_reporting_s']:.1f} s from up to all {r.n} UAVs reporting "
              f"(up: {f['processes_started']} processes started in "
              f"{f['processes_started_in_s']:.1f} s, all reporting "
              f"{f['bus_open_to_reporting_s']:.1f} s after the bus opened), load average "
              f"{f['load_at_up_start']} at start, {f['load_at_reporting']} when all reported")
    if "takeoff_s" in f:
        def took(value, bound: str) -> str:
            return f"{value} s" if value is not None else f"not all within {bound:g} s"

        print(f"   Flight takeoff to {ALT_M:g} m {took(f['takeoff_s'], f['takeoff_bound_s'])}, "
              f"formation start {took(f['start_s'], f['start_bound_s'])}; gains k1={f['gains']['k1']} k2={f['gains']['k2']} "
              f"(spectral radius {f['gains']['spectral_radius']})")


def print_sizes(results: list[Result], skipped: list[int]) -> None:
    print("== Largest swarm in real time (no missed control deadline in the window)")
    print(f"{'UAVs':>5} {'up->rep s':>9} {'flying':>7} {'CPU %':>7} {'%/UAV':>6} {'PSS MB':>7} "
          f"{'steps':>7} {'missed':>7} {'missed%':>7} {'rate Hz':>8} {'load':>11}  verdict")
    for r in results:
        f = r.figures
        load = f"{f.get('load_window_start', '-')}->{f.get('load_window_end', '-')}"
        fraction = f.get("missed_fraction")
        missed_pct = "-" if fraction is None else f"{100 * fraction:.2f}"
        verdict = "real time" if r.real_time else ("FAILED: " + r.error.splitlines()[0]
                                                   if r.error else "misses deadlines")
        print(f"{r.n:>5} {f.get('up_to_reporting_s', '-'):>9} {f.get('flying', '-'):>7} "
              f"{f.get('cpu_pct_total', '-'):>7} {f.get('cpu_pct_per_uav', '-'):>6} "
              f"{f.get('pss_mb_total', '-'):>7} {f.get('steps', '-'):>7} "
              f"{f.get('missed_deadlines', '-'):>7} {missed_pct:>7} "
              f"{f.get('step_rate_hz_median', '-'):>8} "
              f"{load:>11}  {verdict}")
    for n in skipped:
        print(f"{n:>5} skipped: a smaller swarm failed or missed over "
              f"{OVERWHELMED_FRACTION:.0%} of its deadlines (--keep-going runs it)")
    ok = [r.n for r in results if r.real_time]
    print(f"largest swarm flown in real time: {max(ok) if ok else 'none'} of the sizes tried")
    measured = [r for r in results if r.figures.get("step_rate_hz_median")]
    if measured:
        # An estimate, labelled as one. A starved agent steps less often and so spends less
        # CPU: scale each UAV's CPU to the full control rate, from the least starved size.
        best = max(measured, key=lambda r: (r.figures["step_rate_hz_median"], r.n))
        f = best.figures
        per_uav = f["cpu_pct_per_uav"] * (1.0 / SIGMA_S) / f["step_rate_hz_median"]
        capacity = 100.0 * (os.cpu_count() or 1)
        print(f"CPU bound (estimate): {per_uav:.2f} % of one core per UAV at the full "
              f"{1 / SIGMA_S:g} Hz (measured at {best.n} UAVs, {f['step_rate_hz_median']} Hz "
              f"median step rate); the stack alone fills all {os.cpu_count()} cores "
              f"({capacity:.0f} %) at about {capacity / per_uav:.0f} UAVs: no larger swarm can "
              "meet its deadlines here, however quiet the machine")


QUIET_MACHINE = """\
== What a quiet machine would change
- missed deadlines and the largest real-time swarm: deadlines are missed when a process
  waits for a core, which the other engineers' load causes; quiet, they can only improve.
- start-up time (up -> all reporting): dominated by starting 2N+3 Python interpreters and
  importing numpy/zenoh/pymavlink; quiet, it shrinks roughly with the load.
- CPU per UAV: while every agent keeps its 10 Hz it is the stack's own cost, nearly
  load-independent; a starved swarm (step rate under 10 Hz) does less work and reads lower,
  so quiet, a starved size's figure would rise towards the full-rate one (the CPU bound line
  scales for this).
- memory (RSS, PSS): independent of the load."""


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--window", type=float, default=25.0, metavar="S",
                        help="measuring window for 11 UAVs (default 25 s)")
    parser.add_argument("--size-window", type=float, default=20.0, metavar="S",
                        help="measuring window for the other sizes (default 20 s)")
    parser.add_argument("--sizes", default="25,50,100", metavar="N,N,...",
                        help="swarm sizes to try for real time (default 25,50,100)")
    parser.add_argument("--keep-going", action="store_true",
                        help="try every size even after one missed deadlines")
    parser.add_argument("--agents-per-process", type=int, default=1, metavar="K",
                        help="UAVs' agents co-hosted in each agent process (default 1)")
    parser.add_argument("--all-states", action="store_true",
                        help="agents take every UAV's states (`up --all-states`), for comparison")
    args = parser.parse_args()
    if args.agents_per_process < 1:
        parser.error("--agents-per-process must be at least 1")
    # SIGTERM (e.g. from `timeout`) unwinds like Ctrl-C, so the running `up` is still stopped
    signal.signal(signal.SIGTERM, lambda _sig, _frame: sys.exit(143))
    sizes = [int(v) for v in args.sizes.split(",") if v]
    runs_dir = Path(tempfile.mkdtemp(prefix="bench-stack-"))
    print(f"bench_stack: runs in {runs_dir}; load average {load1():.1f} on {os.cpu_count()} "
          f"cores at start", flush=True)

    results = [measure(11, args.window, runs_dir, args.agents_per_process, args.all_states)]
    print_full(results[0])
    skipped: list[int] = []
    for i, n in enumerate(sizes):
        if not args.keep_going and results[-1].overwhelmed and results[-1].n < n:
            skipped = sizes[i:]
            break
        results.append(measure(n, args.size_window, runs_dir, args.agents_per_process, args.all_states))
        print(f"   ({n} UAVs done: {'real time' if results[-1].real_time else 'not real time'}, "
              f"load average {load1():.1f})", flush=True)
    for r in results[1:]:
        print_full(r)
    print_sizes(results, skipped)
    print(QUIET_MACHINE)
    print(json.dumps({"bench": "stack", "sigma_s": SIGMA_S, "cores": os.cpu_count(),
                      "agents_per_process": args.agents_per_process,
                      "results": [{"uavs": r.n, "real_time": r.real_time, "error": r.error,
                                   **r.figures} for r in results],
                      "skipped": skipped}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
