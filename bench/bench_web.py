"""Benchmark: does watching the swarm slow it? `groundstation up` with its web view, 0 and 10 viewers.

Starts ``groundstation up --vehicles N --free-ports`` (which starts the web view), sets the
gains for a 10 Hz control period as bench_stack does (``check --gains auto``, ``gains set``:
tight deadlines show a slow-down first), takes the swarm off and starts formation flight
(bench_stack's ``fly``), then measures windows with a
number of viewers each (default 0, 10, 0, 10: alternating, so that a change of the machine's
load shows as a difference between rounds of the same count rather than as the viewers'
cost). For each window:

- the agents' missed control deadlines and steps (their UavStats at both ends, from the bus);
- CPU (% of one core) of the web view process, of `up` itself, and of all agents together
  (/proc/PID/stat, utime + stime);
- the viewers' side: frames each received per second and the frame size. A viewer is an
  HTTP client reading the page's server-sent-event stream and decoding every frame (as the
  page does before drawing), all in this process, on an asyncio loop of its own thread;
  its CPU (this process's) is printed too. Real browsers also draw: on the viewer's machine,
  not the ground station's, so they are not what is measured here.

    python bench/bench_web.py [--vehicles 11] [--window 20] [--viewers 0,10,0,10]

Prints figures and one JSON line, with the load average next to each window; asserts nothing.
Loopback only; `up` is stopped by its own handle (its SIGTERM stops every child it started).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

import aiohttp  # noqa: E402

from agent.bus.payloads import UavStats  # noqa: E402
from agent.bus.session import SwarmBus  # noqa: E402
from bench_stack import (  # noqa: E402
    SIGMA_S, BenchError, Latest, UpRun, cpu_s, designed_gains, fly, groundstation, load1,
)


class Viewers:
    """``count`` SSE readers of ``url`` on an asyncio loop in a thread of this process."""

    def __init__(self, url: str, count: int) -> None:
        self.url = url
        self.count = count
        self.frames = [0] * count
        self.bytes = [0] * count
        self.errors: list[str] = []
        self._stop: asyncio.Event | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._ready = threading.Event()
        self._thread = threading.Thread(target=lambda: asyncio.run(self._main()), daemon=True)

    async def _viewer(self, session: aiohttp.ClientSession, k: int) -> None:
        try:
            async with session.get(self.url + "api/frames") as resp:
                async for line in resp.content:
                    if line.startswith(b"data: "):
                        frame = json.loads(line[6:])  # what the page does before drawing
                        if frame.get("type") == "frame":
                            self.frames[k] += 1
                            self.bytes[k] += len(line)
        except (aiohttp.ClientError, asyncio.TimeoutError) as exc:
            self.errors.append(f"viewer {k}: {exc}")

    async def _main(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        async with aiohttp.ClientSession() as session:
            tasks = [asyncio.create_task(self._viewer(session, k)) for k in range(self.count)]
            self._ready.set()
            await self._stop.wait()
            for task in tasks:
                task.cancel()
            await asyncio.gather(*tasks, return_exceptions=True)

    def __enter__(self) -> "Viewers":
        if self.count:
            self._thread.start()
            self._ready.wait(10.0)
        return self

    def __exit__(self, *exc) -> None:
        if self.count and self._loop is not None:
            self._loop.call_soon_threadsafe(self._stop.set)
            self._thread.join(10.0)


def measure(up: UpRun, url: str, n: int, viewers: int, window_s: float, stats: Latest) -> dict:
    kinds = up.kinds()
    web = [p for p, k in kinds.items() if k == "web"]
    agents = [p for p, k in kinds.items() if k == "agent"]
    if not web:
        raise BenchError("processes.json lists no web view: `up` did not start one")
    ids = range(1, n + 1)
    with Viewers(url, viewers) as v:
        time.sleep(2.0)  # the streams open and settle before the window
        frames0 = list(v.frames)
        bytes0 = list(v.bytes)
        pids = {"web": web, "up": [up.popen.pid], "agents": agents, "bench (viewers)": [os.getpid()]}
        c0 = {k: [cpu_s(p) for p in ps] for k, ps in pids.items()}
        s0 = stats.snapshot()
        t0, load0 = time.monotonic(), load1()
        time.sleep(window_s)  # the measuring window itself: a benchmark, not a test
        wall_s = time.monotonic() - t0
        c1 = {k: [cpu_s(p) for p in ps] for k, ps in pids.items()}
        frames = [b - a for a, b in zip(frames0, v.frames)]
        sizes = [b - a for a, b in zip(bytes0, v.bytes)]
        errors = list(v.errors)
    after = time.time()
    stats.wait(lambda s: all(i in s and s[i].stamp_s > after for i in ids), 10.0)
    s1 = stats.snapshot()
    steps = missed = 0
    for i in ids:
        a, b = s0.get(i), s1.get(i)
        if isinstance(a, UavStats) and isinstance(b, UavStats):
            steps += b.steps - a.steps
            missed += b.missed_deadlines - a.missed_deadlines
    cpu = {k: round(100.0 * sum(b - a for a, b in zip(c0[k], c1[k]) if a is not None and b is not None)
                    / wall_s, 1) for k in pids}
    return {
        "viewers": viewers, "window_s": round(wall_s, 1),
        "load_start": round(load0, 2), "load_end": round(load1(), 2),
        "steps": steps, "missed_deadlines": missed,
        "cpu_pct": cpu,
        "frames_per_s_per_viewer": round(sum(frames) / len(frames) / wall_s, 2) if frames else None,
        "frame_kb": round(sum(sizes) / sum(frames) / 1024, 2) if sum(frames) else None,
        "viewer_errors": errors,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--vehicles", type=int, default=11, metavar="N", help="swarm size (default 11)")
    parser.add_argument("--window", type=float, default=20.0, metavar="S", help="each window (default 20 s)")
    parser.add_argument("--viewers", default="0,10,0,10", metavar="K,K,...",
                        help="viewers in each window, in order (default 0,10,0,10)")
    args = parser.parse_args()
    signal.signal(signal.SIGTERM, lambda _sig, _frame: sys.exit(143))
    counts = [int(v) for v in args.viewers.split(",") if v]
    n = args.vehicles
    runs_dir = Path(tempfile.mkdtemp(prefix="bench-web-"))
    print(f"bench_web: {n} UAVs at {1 / SIGMA_S:g} Hz control, runs in {runs_dir}; load average {load1():.2f} on "
          f"{os.cpu_count()} cores at start", flush=True)
    ready_timeout_s = 60.0 + 2.0 * n
    up = UpRun(n, runs_dir, duration_s=ready_timeout_s + 600.0 + len(counts) * (args.window + 20),
               ready_timeout_s=ready_timeout_s)
    results = []
    error = None
    try:
        up.wait_reporting(4 * ready_timeout_s + 60.0)
        (web,) = [row for row in up.manifest() if row["name"] == "web"]
        url = f"http://{web['argv'][web['argv'].index('--listen') + 1]}/"
        endpoint = up.zenoh_endpoint()
        k1, k2, _radius = designed_gains(n)
        groundstation("gains", "set", f"{k1!r},{k2!r}", "--sigma", f"{SIGMA_S:g}",
                      "--zenoh", endpoint, "--timeout", "60")
        flight = fly(endpoint, n, 60.0 + n, 30.0 + n / 2)
        print(f"flying: {flight}; web view {url}", flush=True)
        with SwarmBus(endpoint) as bus:
            stats = Latest()
            bus.on_stats(stats)
            for count in counts:
                r = measure(up, url, n, count, args.window, stats)
                results.append(r)
                print(f"{count:2d} viewers: missed {r['missed_deadlines']} of {r['steps']} steps; "
                      f"CPU % web {r['cpu_pct']['web']}, up {r['cpu_pct']['up']}, agents "
                      f"{r['cpu_pct']['agents']}, viewers (this process) {r['cpu_pct']['bench (viewers)']}; "
                      f"{r['frames_per_s_per_viewer']} frames/s per viewer of {r['frame_kb']} KB; "
                      f"load average {r['load_start']} -> {r['load_end']}"
                      + (f"; errors {r['viewer_errors']}" if r["viewer_errors"] else ""), flush=True)
    except (BenchError, subprocess.TimeoutExpired, OSError, KeyError, ValueError) as exc:
        error = str(exc)
        print(f"bench_web failed: {error}", flush=True)
    finally:
        code = up.stop()
    print(json.dumps({"bench": "web", "uavs": n, "sigma_s": SIGMA_S, "cores": os.cpu_count(), "error": error,
                      "up_exit_code": code, "windows": results}))
    return 0 if error is None else 1


if __name__ == "__main__":
    sys.exit(main())
