"""Benchmark: `groundstation up --scenario demo` flown K times natively (and, with --compose,
the compose demo a few times), each run's nearest UAV pair by the vehicles' own positions and
the agents' step timing.

    python bench/bench_demo_runs.py [--runs 5] [--speedup 2] [--shield on|off] [--compose 0]

Natively each run is `groundstation up --vehicles 11 --scenario demo --json --free-ports`
(its own run folder under a temporary directory); the summary's `min_separation_m` and
`closest_pair` are from the vehicles' telemetry (groundstation.separations), `agent_timing`
from the agents' stats (groundstation.step_timing). With --compose N the demo is also flown N
times by docker/compose.yaml at the same speedup (a Docker engine and the image built by
docker/build.sh needed), read from the ground-station container's summary. Prints one row per run and one JSON line.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
UP_TIMEOUT_S = 900


def native_run(speedup: float, shield: str) -> dict:
    with tempfile.TemporaryDirectory(prefix="bench-demo-") as runs:
        argv = [sys.executable, "-m", "groundstation.cli", "up", "--vehicles", "11", "--scenario", "demo",
                "--json", "--free-ports", "--runs-dir", runs, "--speedup", str(speedup)]
        if shield == "off":
            argv += ["--shield", "off"]
        done = subprocess.run(argv, capture_output=True, text=True, timeout=UP_TIMEOUT_S, cwd=ROOT)
        lines = [line for line in done.stdout.splitlines() if line.startswith("{")]
        if not lines:
            return {"error": f"exit {done.returncode}: {done.stderr[-500:]}"}
        return json.loads(lines[-1])


def _free_port(kind: int) -> int:
    with socket.socket(socket.AF_INET, kind) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def compose_run(speedup: float) -> dict:
    """One `docker compose up` of docker/compose.yaml (as tests/docker/test_compose.py runs it:
    its own project name and free published ports); the ground station's summary."""
    project = f"benchdemo{os.getpid()}"
    env = {**os.environ, "SWARM_SPEEDUP": f"{speedup:g}", "COMPOSE_PROJECT_NAME": project,
           "SWARM_ROUTER_PORT": str(_free_port(socket.SOCK_STREAM)),
           **{f"SWARM_VEHICLE_{i}_PORT": str(_free_port(socket.SOCK_DGRAM)) for i in range(1, 12)}}
    compose = ["docker", "compose", "-p", project]
    cwd = ROOT / "docker"
    try:
        up = subprocess.run([*compose, "up", "-d"], capture_output=True, text=True, timeout=600, env=env, cwd=cwd)
        if up.returncode != 0:
            return {"error": f"compose up exit {up.returncode}: {up.stderr[-500:]}"}
        gs = f"{project}_groundstation_1"
        subprocess.run(["docker", "wait", gs], capture_output=True, timeout=UP_TIMEOUT_S)
        logs = subprocess.run(["docker", "logs", gs], capture_output=True, text=True, timeout=60)
        docs = [line for line in logs.stdout.splitlines() if line.startswith("{")]
        return json.loads(docs[-1]) if docs else {"error": f"no summary: {logs.stderr[-500:]}"}
    finally:
        subprocess.run([*compose, "down", "--volumes", "--remove-orphans", "--timeout", "5"],
                       capture_output=True, timeout=120, env=env, cwd=cwd)


def row(kind: str, n: int, s: dict) -> str:
    if "error" in s:
        return f"{kind:>8} {n:>3}  failed: {s['error']}"
    t = s.get("agent_timing", {})
    sh = s.get("shield", {})
    return (f"{kind:>8} {n:>3} {str(s.get('ok')):>5} {s.get('min_separation_m')!s:>8} "
            f"{str(s.get('closest_pair')):>9} {s.get('collisions')!s:>4} "
            f"{s.get('min_intruder_distance_m')!s:>8} {str(t.get('synchronous')):>5} "
            f"{t.get('missed_slots')!s:>6} {t.get('late_states')!s:>6}/{t.get('used_states')!s:<7} "
            f"{t.get('worst_arrival_p99_ms')!s:>9} {t.get('worst_age_p99_s')!s:>8} "
            f"{sh.get('interventions')!s:>6} {sh.get('infeasible_steps')!s:>5}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--speedup", type=float, default=2.0)
    parser.add_argument("--shield", choices=("on", "off"), default="on")
    parser.add_argument("--compose", type=int, default=0, help="compose demo runs (needs Docker)")
    args = parser.parse_args()
    load = os.getloadavg()
    print(f"demo runs, 11 UAVs, speedup {args.speedup:g}, shield {args.shield}; load average "
          f"{load[0]:.1f} {load[1]:.1f} {load[2]:.1f} at start on {os.cpu_count()} cores", flush=True)
    print(f"{'kind':>8} {'run':>3} {'ok':>5} {'min sep':>8} {'pair':>9} {'coll':>4} {'intruder':>8} "
          f"{'sync':>5} {'missed':>6} {'late/used':>14} {'arr p99ms':>9} {'age p99s':>8} "
          f"{'shield':>6} {'infs':>5}", flush=True)
    results = []
    for n in range(1, args.runs + 1):
        s = native_run(args.speedup, args.shield)
        results.append({"kind": "native", **s})
        print(row("native", n, s), flush=True)
    for n in range(1, args.compose + 1):
        s = compose_run(args.speedup)
        results.append({"kind": "compose", **s})
        print(row("compose", n, s), flush=True)
    collided = [r for r in results if r.get("collisions")]
    print(f"{len(results)} runs, {len(collided)} with a collision; load average at end "
          f"{os.getloadavg()[0]:.1f}", flush=True)
    print(json.dumps({"bench": "demo_runs", "load_average": load, "runs": [
        {k: r.get(k) for k in ("kind", "ok", "min_separation_m", "closest_pair", "collisions",
                               "min_intruder_distance_m", "agent_timing", "shield", "error")}
        for r in results]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
