"""How long a verified swarm mission upload takes: N simvehicles, K waypoints each.

    python bench/bench_mission_upload.py [--vehicles 11] [--items 100] [--rounds 3]

Starts one ``simvehicle --count N`` on free loopback ports, then times ``upload_targets``
(backup download, upload, read-back of every vehicle's offset copy) and prints the figures.
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from agent.maths.shapes import make_shape  # noqa: E402
from groundstation.mission_upload import direct_targets, upload_targets  # noqa: E402
from groundstation.missions import parse_mission  # noqa: E402
from tests.groundstation.simvehicles import HOME, SimVehicles  # noqa: E402


def route(items: int) -> str:
    lines = ["QGC WPL 110", f"0\t1\t0\t16\t0\t0\t0\t0\t{HOME[0]}\t{HOME[1]}\t{HOME[2]}\t1"]
    for k in range(1, items + 1):
        lines.append(f"{k}\t0\t3\t16\t0\t0\t0\t0\t{HOME[0] + 1e-5 * k:.7f}\t{HOME[1] + 1e-5 * (k % 7):.7f}\t20\t1")
    return "\n".join(lines) + "\n"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--vehicles", type=int, default=11)
    p.add_argument("--items", type=int, default=100)
    p.add_argument("--rounds", type=int, default=3)
    args = p.parse_args()
    mission = parse_mission(route(args.items))
    offsets = make_shape("v", args.vehicles, 10.0)
    with SimVehicles(args.vehicles) as sv:
        times = []
        for _ in range(args.rounds):
            start = time.perf_counter()
            report = asyncio.run(upload_targets(direct_targets(sv.urls), mission, offsets, HOME,
                                                say=lambda _text: None))
            times.append(time.perf_counter() - start)
            assert report.exit_code == 0, [v.error for v in report.vehicles]
    # the first round's backup is empty (fresh vehicles); the later ones download a full mission
    print(f"{args.vehicles} vehicles x {args.items + 1} items, backup + upload + read-back: "
          f"first {times[0]:.2f} s, then median {statistics.median(times[1:] or times):.2f} s "
          f"over {args.rounds} rounds")
    return 0


if __name__ == "__main__":
    sys.exit(main())
