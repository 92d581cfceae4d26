"""State deliveries per control step against swarm size: every UAV's states, its neighbours', or what an agent needs.

    python bench/bench_deliveries.py [--sizes 10,25,50,100] [--steps 40] [--k 4]

Starts a real `groundstation router` on a free loopback port and N SwarmBus clients in this
process, one per UAV as agents have. Each step every UAV publishes one UavState; each UAV
subscribes either to every state of the swarm (``all``: ``on_states(cb)``, what the agents do
today) or to its topology neighbours' only (``neighbours``: ``on_states(cb, ids=...)`` over a
knn graph of ``--k`` nearest in the V, per-UAV keys the router routes) or to what an agent's
process takes (``interest``, what the agents do: each UAV holds its region token for its place
in the V, watches the others' through the router, and subscribes to agent.interest.wanted_ids
of its neighbours and its reach at the default sensing radius and speed). A step ends once every
expected state arrived (or after a second). Prints per size and mode: deliveries per step
(summed, per UAV), states lost, and CPU per step of the router and of this process (the N
clients), ms; then one JSON line. Asserts nothing. CPU figures are under the machine's load:
read them next to the load average printed.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import threading
import time

import numpy as np

from agent.bus import payloads as p
from agent.bus.session import SwarmBus
from agent.interest import Hosted, reach_m, wanted_ids
from agent.maths import shapes, topology
from agent.maths.avoidance import AvoidanceParams
from agent.settings import DEFAULT_LIMITS

SWARM = "bench"
STEP_TIMEOUT_S = 1.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _cpu_s(pid: int) -> float:
    fields = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _state(uav_id: int, seq: int) -> p.UavState:
    return p.UavState(id=uav_id, seq=seq, stamp_s=time.time(), pos_ned_m=[1.0, 2.0, -10.0],
                      vel_ned_mps=[0.0, 0.0, 0.0], mode="formation", armed=True)


class Tally:
    """Deliveries of each step (by the state's seq), waitable."""

    def __init__(self) -> None:
        self.cond = threading.Condition()
        self.by_seq: dict[int, int] = {}

    def __call__(self, state: p.UavState, _recv_s: float) -> None:
        with self.cond:
            self.by_seq[state.seq] = self.by_seq.get(state.seq, 0) + 1
            self.cond.notify_all()

    def wait(self, seq: int, expected: int) -> int:
        with self.cond:
            self.cond.wait_for(lambda: self.by_seq.get(seq, 0) >= expected, STEP_TIMEOUT_S)
            return self.by_seq.get(seq, 0)


def _interest(buses: list[SwarmBus], places, neighbours) -> dict[int, frozenset[int]]:
    """Each UAV's wanted ids, from the region tokens as its own bus sees them."""
    n = len(buses)
    cells = [dict() for _ in buses]
    cond = threading.Condition()

    def watcher(seen: dict):
        def on_change(uav_id, cell, appeared):
            with cond:
                if appeared:
                    seen[uav_id] = cell
                cond.notify_all()
        return on_change
    for uav_id, bus in enumerate(buses, start=1):
        bus.place(uav_id, places[uav_id - 1])
        bus.watch_regions(watcher(cells[uav_id - 1]))
    with cond:
        if not cond.wait_for(lambda: all(len(c) == n for c in cells), 30):
            raise RuntimeError("region tokens did not all arrive within 30 s")
    reach = reach_m(AvoidanceParams().sense_radius_m, DEFAULT_LIMITS.max_speed_mps)
    return {i: wanted_ids([Hosted(i, tuple(places[i - 1]), frozenset(neighbours[i]), reach)],
                          cells[i - 1], range(1, n + 1)) for i in range(1, n + 1)}


def run_size(endpoint: str, router_pid: int, n: int, mode: str, steps: int, k: int) -> dict:
    places = np.column_stack([shapes.make_shape("v", n, 5.0), np.full(n, -10.0)])
    w = topology.make_topology("knn", n, positions=places[:, :2], k=k)
    neighbours = {i + 1: {int(j) + 1 for j in np.flatnonzero(w[i])} for i in range(n)}
    tally = Tally()
    buses = [SwarmBus(endpoint, SWARM).open() for _ in range(n)]
    try:
        wanted = {i: None for i in neighbours} if mode == "all" else (
            neighbours if mode == "neighbours" else _interest(buses, places, neighbours))
        expected = n * n if mode == "all" else sum(len(ids) for ids in wanted.values())
        for uav_id, bus in enumerate(buses, start=1):
            bus.on_states(tally, ids=wanted[uav_id])
        # warm up until a whole step arrives: subscriptions take a moment to reach the router
        seq = 0
        deadline = time.monotonic() + 30
        while True:
            for uav_id, bus in enumerate(buses, start=1):
                bus.publish(_state(uav_id, seq))
            if tally.wait(seq, expected) >= expected or time.monotonic() > deadline:
                break
            seq += 1
        first = seq + 1
        cpu0 = (_cpu_s(router_pid), time.process_time())
        got = 0
        for seq in range(first, first + steps):
            for uav_id, bus in enumerate(buses, start=1):
                bus.publish(_state(uav_id, seq))
            got += tally.wait(seq, expected)
        router_s, client_s = _cpu_s(router_pid) - cpu0[0], time.process_time() - cpu0[1]
    finally:
        for bus in buses:
            bus.close()
    return {"uavs": n, "mode": mode, "mean_degree": float(w.sum() / n),
            "deliveries_per_step": got / steps, "per_uav_per_step": got / steps / n,
            "lost_per_step": (expected * steps - got) / steps,
            "router_cpu_ms_per_step": 1000 * router_s / steps,
            "clients_cpu_ms_per_step": 1000 * client_s / steps}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", default="10,25,50,100")
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--k", type=int, default=4, help="nearest neighbours of each UAV's knn graph")
    args = ap.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    print(f"load average at start: {os.getloadavg()}", flush=True)
    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    router = subprocess.Popen([sys.executable, "-m", "groundstation.commands.router", "--listen", endpoint],
                              stdout=subprocess.PIPE, text=True)
    rows = []
    try:
        assert router.stdout.readline().startswith("router ready"), "router did not start"
        print(f"{'UAVs':>5} {'mode':>10} {'degree':>6} {'deliv/step':>10} {'per UAV':>8} "
              f"{'lost/step':>9} {'router ms':>9} {'clients ms':>10}")
        for n in sizes:
            for mode in ("all", "neighbours", "interest"):
                r = run_size(endpoint, router.pid, n, mode, args.steps, args.k)
                rows.append(r)
                print(f"{n:>5} {mode:>10} {r['mean_degree']:>6.1f} {r['deliveries_per_step']:>10.1f} "
                      f"{r['per_uav_per_step']:>8.1f} {r['lost_per_step']:>9.2f} "
                      f"{r['router_cpu_ms_per_step']:>9.2f} {r['clients_cpu_ms_per_step']:>10.2f}",
                      flush=True)
    finally:
        router.terminate()
        router.wait(20)
    print(f"load average at end: {os.getloadavg()}")
    print(json.dumps({"bench": "deliveries", "k": args.k, "rows": rows}))


if __name__ == "__main__":
    main()
