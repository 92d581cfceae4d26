"""Benchmark: the distributed swarm against the agents' own step in lock step, K times.

    python bench/bench_sync_agreement.py [--runs 3]

Each run is tests/agent/test_e2e_swarm.py (the whole module: its tests hand the swarm on to
each other) on a fresh 11-UAV swarm (real agents, simvehicles and a router; speedup 2): the formation error curve of
the distributed run (its slot-k states) against groundstation.agent_lockstep flown from the
same slot-k0 states with the same settings and simvehicle's vehicle response, as % RMS of the
reference curve; and the UAVs that entered avoidance in the crossing, distributed and lock
step. The tests assert loosely (20 % RMS, sets within two UAVs); this prints the figures.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TESTS = "tests/agent/test_e2e_swarm.py"
RMS = re.compile(r"formation error curve against the agents' lock step: ([\d.]+) % RMS \((\d+) slot states missing\)")
AVOIDED = re.compile(r"UAVs that avoided: \[([\d, ]*)\]; in the agents' lock step: \[([\d, ]*)\]")
NEAREST = re.compile(r"nearest UAV pair ([\d.]+) m")


def ids(text: str) -> list[int]:
    return [int(v) for v in text.split(",") if v.strip()]


def one_run() -> dict:
    done = subprocess.run([sys.executable, "-m", "pytest", "-s", "-q", "-p", "no:cacheprovider", TESTS],
                          capture_output=True, text=True, cwd=ROOT, timeout=1800)
    out = done.stdout
    rms, avoided, nearest = RMS.search(out), AVOIDED.search(out), NEAREST.search(out)
    return {"passed": done.returncode == 0,
            "rms_pct": float(rms.group(1)) if rms else None,
            "missing_slot_states": int(rms.group(2)) if rms else None,
            "avoided": ids(avoided.group(1)) if avoided else None,
            "avoided_lockstep": ids(avoided.group(2)) if avoided else None,
            "nearest_pair_m": float(nearest.group(1)) if nearest else None,
            "tail": None if done.returncode == 0 else out[-800:]}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    args = parser.parse_args()
    load = os.getloadavg()
    print(f"sync agreement, {args.runs} runs; load average {load[0]:.1f} {load[1]:.1f} {load[2]:.1f} "
          f"at start on {os.cpu_count()} cores", flush=True)
    print(f"{'run':>3} {'passed':>6} {'form err RMS %':>14} {'missing':>7} {'nearest m':>9}  avoided (distributed | lock step)")
    runs = []
    for n in range(1, args.runs + 1):
        r = one_run()
        runs.append(r)
        print(f"{n:>3} {str(r['passed']):>6} {r['rms_pct']!s:>14} {r['missing_slot_states']!s:>7} "
              f"{r['nearest_pair_m']!s:>9}  {r['avoided']} | {r['avoided_lockstep']}", flush=True)
        if r["tail"]:
            print(r["tail"], flush=True)
    print(f"load average at end {os.getloadavg()[0]:.1f}")
    print(json.dumps({"bench": "sync_agreement", "load_average": load, "runs": runs}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
