"""Benchmark: swarm-agent CPU and memory per UAV at 10 Hz and 20 Hz for 11 agents, with loop
latency (vehicle state read -> setpoint handed to the vehicle link) and neighbour state age.

Runs a real local swarm (router, one simvehicle process for 11 vehicles, 11 swarm-agent
processes) at real time, flies the paper's V, and measures each agent over a window of
formation flight: CPU from /proc (user + system time over the window, % of one core), resident
memory (a co-hosting process's, split between its UAVs), and the agents' own UavStats percentiles. Prints a table per rate and one JSON line.

    python bench/bench_agent.py [--seconds 20] [--uavs 11] [--agents-per-process 1] [--delta-fraction 0.4]

Aim (issue 4): p99 latency under 5 ms, neighbour age under two control periods. On a loaded
machine the figures say as much about the other processes as about the agent.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agent.bus.payloads import FormationSetting, GainsSetting  # noqa: E402
from agent.maths.shapes import make_shape  # noqa: E402
from agent.slots import DEFAULT_DELTA_FRACTION  # noqa: E402
from groundstation.step_timing import step_timing  # noqa: E402
from tests.agent.swarm_harness import Swarm  # noqa: E402

TICK_S = os.sysconf("SC_CLK_TCK")
PAGE_B = os.sysconf("SC_PAGE_SIZE")


def cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK_S  # utime, stime


def rss_mb(pid: int) -> float:
    return int(Path(f"/proc/{pid}/statm").read_text().split()[1]) * PAGE_B / 2**20


def run_rate(n: int, rate_hz: float, seconds: float, agents_per_process: int,
             delta_fraction: float) -> dict:
    sigma_s = 1.0 / rate_hz
    swarm = Swarm(n, Path(tempfile.mkdtemp(prefix="bench-agent-")), speedup=1.0, name="bench",
                  agents_per_process=agents_per_process)
    try:
        swarm.start()
        ids = list(range(1, n + 1))
        swarm.set_origin()
        swarm.publish(GainsSetting(k1=0.4, k2=0.39, sigma_s=sigma_s, step_delay_fraction=delta_fraction))
        swarm.publish(FormationSetting(offsets_ned_m=make_shape("v", n, 4.0), shape="v", alt_m=10.0))
        swarm.take_off_and_start()
        pids = {i: swarm.agents[i].pid for i in ids}
        c0 = {i: cpu_s(p) for i, p in pids.items()}
        t0 = time.monotonic()
        time.sleep(seconds)  # the measuring window itself: a benchmark, not a test
        wall = time.monotonic() - t0
        # per UAV: its process's share, split evenly between the UAVs it hosts
        hosted = {p: sum(q == p for q in pids.values()) for p in pids.values()}
        cpu = {i: 100.0 * (cpu_s(p) - c0[i]) / wall / hosted[p] for i, p in pids.items()}
        mem = {i: rss_mb(p) / hosted[p] for i, p in pids.items()}
        t = time.time()
        stats = swarm.wait_for(lambda _, st: all(i in st and st[i].stamp_s > t for i in ids) and st,
                               10, "fresh stats")
        vehicle_cpu = None
        if swarm.vehicles is not None:
            vehicle_cpu = cpu_s(swarm.vehicles.pid)
        return {
            "rate_hz": rate_hz,
            "uavs": n,
            "agents_per_process": agents_per_process,
            "cpu_pct_per_uav_median": statistics.median(cpu.values()),
            "cpu_pct_per_uav_max": max(cpu.values()),
            "rss_mb_per_uav_median": statistics.median(mem.values()),
            "latency_ms_p50_median": statistics.median(stats[i].loop_latency_p50_ms for i in ids),
            "latency_ms_p99_max": max(stats[i].loop_latency_p99_ms for i in ids),
            "neighbour_age_s_p50_median": statistics.median(stats[i].neighbour_age_p50_s for i in ids),
            "neighbour_age_s_p99_max": max(stats[i].neighbour_age_p99_s for i in ids),
            "neighbour_age_p99_periods": max(stats[i].neighbour_age_p99_s for i in ids) / sigma_s,
            "missed_deadlines": sum(stats[i].missed_deadlines for i in ids),
            "steps": sum(stats[i].steps for i in ids),
            "arrival_ms_p50_median": statistics.median(stats[i].arrival_p50_ms for i in ids),
            "arrival_ms_p99_max": max(stats[i].arrival_p99_ms for i in ids),
            "delta_ms": stats[1].step_delay_s * 1e3,
            "step_timing": step_timing(stats[i] for i in ids).as_dict(),
            "simvehicle_cpu_s_since_start": vehicle_cpu,
        }
    finally:
        swarm.stop()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0, help="measuring window per rate")
    parser.add_argument("--uavs", type=int, default=11)
    parser.add_argument("--agents-per-process", type=int, default=1, metavar="K",
                        help="UAVs' agents per swarm-agent process (swarm-agent --ids)")
    parser.add_argument("--delta-fraction", type=float, default=DEFAULT_DELTA_FRACTION, metavar="F",
                        help="the gains setting's step_delay_fraction: delta = F x the period "
                             f"(default {DEFAULT_DELTA_FRACTION})")
    args = parser.parse_args()
    load = os.getloadavg()[0]
    results = [run_rate(args.uavs, rate, args.seconds, args.agents_per_process, args.delta_fraction) for rate in (10.0, 20.0)]
    print(f"swarm-agent, {args.uavs} agents, {args.agents_per_process} per process, {args.seconds:g} s window "
          f"each (load average {load:.1f} on {os.cpu_count()} cores at start, "
          f"{os.getloadavg()[0]:.1f} at end)")
    print(f"{'rate':>6} {'cpu %/UAV':>12} {'max':>6} {'MB/UAV':>7} {'lat p50 ms':>10} "
          f"{'lat p99 ms':>10} {'age p50 s':>9} {'age p99 s':>9} {'p99/period':>10} {'missed':>6} "
          f"{'arrival p50/p99 ms':>18} {'delta ms':>8} {'late states':>11}")
    for r in results:
        print(f"{r['rate_hz']:>5g}Hz {r['cpu_pct_per_uav_median']:>12.1f} {r['cpu_pct_per_uav_max']:>6.1f} "
              f"{r['rss_mb_per_uav_median']:>7.1f} {r['latency_ms_p50_median']:>10.2f} "
              f"{r['latency_ms_p99_max']:>10.2f} {r['neighbour_age_s_p50_median']:>9.3f} "
              f"{r['neighbour_age_s_p99_max']:>9.3f} {r['neighbour_age_p99_periods']:>10.2f} "
              f"{r['missed_deadlines']:>6d} "
              f"{r['arrival_ms_p50_median']:>8.1f} / {r['arrival_ms_p99_max']:<7.1f} {r['delta_ms']:>8.0f} "
              f"{r['step_timing']['late_states']:>5d} of {r['step_timing']['used_states'] + r['step_timing']['late_states']}")
    print(json.dumps({"bench": "agent", "load_average": load, "results": results}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
