"""Swarm bus figures: payload codec cost, settings fetch, presence after SIGKILL, state latency and loss.

    python bench/bench_bus.py [--agents 11] [--rate-hz 20] [--duration-s 5]

Starts a real `groundstation router` on a free loopback port and ``--agents`` publisher
processes (each one SwarmBus client publishing UavState at ``--rate-hz``, like an agent); this
process subscribes to every state and measures latency (receive time - sender stamp, one
clock on one machine) and lost samples (sequence gaps). Prints figures; asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import signal
import socket
import statistics
import subprocess
import sys
import threading
import time

import numpy as np

from agent.bus import payloads as p


def _state(uav_id: int, seq: int) -> p.UavState:
    return p.UavState(
        id=uav_id, seq=seq, stamp_s=time.time(), pos_ned_m=[1.5 * seq, -2.25, -10.0], vel_ned_mps=[1.0, 0.5, 0.0],
        mode="formation", armed=True, flight_mode="GUIDED", autopilot="ardupilot", neighbours=[i for i in (1, 2, 3, 4) if i != uav_id][:3],
        revisions={"formation": time.time_ns(), "gains": time.time_ns()},
    )


def bench_codec(n: int = 20000) -> None:
    state = _state(3, 1)
    key = p.key_for("bench", state)
    data = p.encode(state)
    t0 = time.perf_counter()
    for _ in range(n):
        p.encode(state)
    t1 = time.perf_counter()
    for _ in range(n):
        p.decode(key, data)
    t2 = time.perf_counter()
    print(f"UavState: {len(data)} bytes; encode {1e6 * (t1 - t0) / n:.1f} us, decode+validate {1e6 * (t2 - t1) / n:.1f} us")


def publisher(endpoint: str, uav_id: int, rate_hz: float, duration_s: float) -> int:
    """One agent-like publisher process: states at a fixed rate on absolute deadlines."""
    from agent.bus.session import SwarmBus

    with SwarmBus(endpoint, "bench") as bus:
        print("ready", flush=True)
        sys.stdin.readline()  # go
        period = 1.0 / rate_hz
        start = time.monotonic()
        seq = 0
        while seq * period < duration_s:
            bus.publish(_state(uav_id, seq))
            seq += 1
            delay = start + seq * period - time.monotonic()
            if delay > 0:
                time.sleep(delay)
        print(json.dumps({"sent": seq}), flush=True)
        sys.stdin.readline()  # wait until the receiver is done before closing
    return 0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def bench_latency(agents: int, rate_hz: float, duration_s: float) -> None:
    from agent.bus.session import SwarmBus

    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    router = subprocess.Popen(
        [sys.executable, "-m", "groundstation.cli", "router", "--listen", endpoint], stdout=subprocess.PIPE, text=True
    )
    pubs: list[subprocess.Popen] = []
    try:
        assert router.stdout.readline().startswith("router ready")
        latencies: list[float] = []
        last_seq: dict[int, int] = {}
        gaps = [0]
        lock = threading.Condition()

        def on_state(state: p.UavState, recv_s: float) -> None:
            with lock:
                latencies.append(recv_s - state.stamp_s)
                prev = last_seq.get(state.id, -1)
                gaps[0] += max(0, state.seq - prev - 1)
                last_seq[state.id] = state.seq
                lock.notify_all()

        with SwarmBus(endpoint, "bench") as bus:
            bus.on_states(on_state)
            for i in range(agents):
                pubs.append(subprocess.Popen(
                    [sys.executable, __file__, "--publisher", endpoint, str(i + 1), str(rate_hz), str(duration_s)],
                    stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                ))
            for proc in pubs:
                assert proc.stdout.readline().strip() == "ready"
            for proc in pubs:
                proc.stdin.write("go\n")
                proc.stdin.flush()
            sent = sum(json.loads(proc.stdout.readline())["sent"] for proc in pubs)
            with lock:  # the last samples may still be in flight
                lock.wait_for(lambda: len(latencies) >= sent, timeout=2.0)
            for proc in pubs:
                proc.stdin.write("done\n")
                proc.stdin.flush()
            for proc in pubs:
                proc.wait(10)
            with lock:
                lat_ms = np.array(latencies) * 1e3
                got, lost = len(latencies), gaps[0]
        print(
            f"{agents} publishers x {rate_hz:g} Hz for {duration_s:g} s through one router: "
            f"received {got}/{sent} (sequence gaps {lost}); latency median {np.median(lat_ms):.2f} ms, "
            f"p99 {np.percentile(lat_ms, 99):.2f} ms, max {lat_ms.max():.2f} ms"
        )
        print(f"bad payloads {bus.counters.bad_payloads}")
    finally:
        for proc in pubs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        router.send_signal(signal.SIGTERM)
        router.wait(10)


def bench_fetch(members: int = 5, rounds: int = 20) -> None:
    import zenoh

    from agent.bus import zconfig
    from agent.bus.session import SwarmBus
    from agent.bus.settings import SettingsStore

    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    settings = [p.GainsSetting(k1=0.4, k2=0.5, sigma_s=0.1), p.FormationSetting(offsets_ned_m=np.zeros((11, 2)))]
    with zenoh.open(zconfig.router_config([endpoint])):
        buses = [SwarmBus(endpoint, "bench").open() for _ in range(members + 1)]
        try:
            for i, bus in enumerate(buses[:-1]):
                bus.serve_settings(SettingsStore(settings))
                bus.declare_presence(i + 1)
            joiner = buses[-1]
            joiner.watch_presence().wait_present(set(range(1, members + 1)), 10.0)
            times = []
            for _ in range(rounds):
                t0 = time.perf_counter()
                got = joiner.fetch_settings()
                times.append(time.perf_counter() - t0)
                assert set(got) == {"gains", "formation"}
            print(f"fetch_settings from {members} members: median {1e3 * statistics.median(times):.2f} ms, "
                  f"max {1e3 * max(times):.2f} ms")
        finally:
            for bus in buses:
                bus.close()


_HOLDER = """
import sys
from agent.bus.session import SwarmBus
with SwarmBus(sys.argv[1], "bench") as bus:
    bus.declare_presence(int(sys.argv[2]))
    print("ready", flush=True)
    sys.stdin.readline()
"""


def bench_presence(rounds: int = 5) -> None:
    """Time from SIGKILL of a token holder to the leave event at a watcher."""
    import queue

    import zenoh

    from agent.bus import zconfig
    from agent.bus.session import SwarmBus

    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    leave_ms = []
    with zenoh.open(zconfig.router_config([endpoint])), SwarmBus(endpoint, "bench") as bus:
        left: queue.Queue = queue.Queue()
        watcher = bus.watch_presence(on_leave=lambda i: left.put(time.monotonic()))
        for i in range(rounds):
            proc = subprocess.Popen([sys.executable, "-c", _HOLDER, endpoint, str(i + 1)],
                                    stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
            assert proc.stdout.readline().strip() == "ready"
            assert watcher.wait_present({i + 1}, 10.0)
            t0 = time.monotonic()
            proc.kill()
            leave_ms.append(1e3 * (left.get(timeout=30.0) - t0))
            proc.wait()
    print(f"presence: SIGKILLed holder gone at the watcher after median {statistics.median(leave_ms):.1f} ms, "
          f"max {max(leave_ms):.1f} ms ({rounds} rounds)")


def main() -> int:
    if len(sys.argv) > 1 and sys.argv[1] == "--publisher":
        endpoint, uav_id, rate_hz, duration_s = sys.argv[2:6]
        return publisher(endpoint, int(uav_id), float(rate_hz), float(duration_s))
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agents", type=int, default=11)
    parser.add_argument("--rate-hz", type=float, default=20.0)
    parser.add_argument("--duration-s", type=float, default=5.0)
    args = parser.parse_args()
    bench_codec()
    bench_fetch()
    bench_presence()
    bench_latency(args.agents, args.rate_hz, args.duration_s)
    return 0


if __name__ == "__main__":
    sys.exit(main())
